"""Expert benchmark in the form of the paper's Table 3 (plus Tables 1–2 failure modes).

On a fixed problem set per scene type (job seed, scene indices, pairs per scene all fixed), for
each expert: success rate, time per accepted trajectory (median, p95 of the per-trajectory
total_time_s), accepted trajectories per core-hour (accepted / summed solve wall time, one
process), the paper's smooth % (both SPARC < −1.6; see experts/metrics.py for why this reads
inverted), failure modes, EE path length and orientation travelled (mean ± std over accepted).
For the Global expert also: path length vs AIT* budget on a subset, including a paper-style
budget (20 s, with the paper's 15 s minimum once a solution exists).

    .venv/bin/python bench/experts.py --quick                 # a few problems per type
    .venv/bin/python bench/experts.py --per-type 50 --expert both

Writes bench/results/experts.json and prints markdown tables. Single process: run it on an idle
core for throughput figures (the machine's load is recorded in the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

# This file is named like the `experts` package: drop bench/ from sys.path so imports find the package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

SCENE_TYPES = ("tabletop", "cubby", "merged_cubby", "dresser")
PAPER = {  # Table 3 / appendix C of the paper
    "hybrid": {"ee_path_length_cm": "57 ± 31", "ee_rotation_deg": "95 ± 52", "smooth_pct_cubby": 99.22, "s_per_problem": 6.82},
    "global": {"ee_path_length_cm": "61 ± 39", "ee_rotation_deg": "113 ± 55", "smooth_pct_cubby": 56.86, "s_per_problem": 16.56},
}


def build_problem_set(per_type: int, job_seed: int, pairs_per_scene: int) -> dict[str, list]:
    """`per_type` ProblemPairs per scene type (neutral and task alternating by scene)."""
    from scenes.exceptions import ScenesError
    from scenes.generate import generate_scene, make_pairs, scene_rng

    out: dict[str, list] = {}
    for t_i, scene_type in enumerate(SCENE_TYPES):
        pairs: list = []
        index = 0
        while len(pairs) < per_type and index < 20 * per_type + 20:
            rng = scene_rng(job_seed + t_i, index)
            problem_type = ("neutral", "task")[index % 2]
            try:
                scene = generate_scene(scene_type, None, rng)
                pairs += make_pairs(scene, problem_type, rng, max_pairs=pairs_per_scene, job_seed=job_seed + t_i,
                                    scene_index=index)
            except ScenesError:
                pass
            index += 1
        out[scene_type] = pairs[:per_type]
    return out


def run_expert(name: str, config, problems: dict[str, list], seed: int) -> dict:
    from experts.metrics import is_smooth_paper
    from experts.registry import get_expert

    expert = get_expert(name, config)
    rows = {}
    for scene_type, pairs in problems.items():
        outcomes, walls = [], []
        for i, pair in enumerate(pairs):
            rng = np.random.default_rng([seed, i])
            t0 = time.perf_counter()
            try:
                fwd, bwd = expert.solve_pair(pair, rng)
            except Exception as exc:  # noqa: BLE001 - a crash is a result here too
                print(f"{name} {scene_type} pair {i}: {type(exc).__name__}: {exc}", file=sys.stderr)
                walls.append(time.perf_counter() - t0)
                outcomes += [None, None]
                continue
            walls.append(time.perf_counter() - t0)
            outcomes += [fwd, bwd]
        rows[scene_type] = summarize(outcomes, walls, is_smooth_paper)
    return rows


def summarize(outcomes, walls, is_smooth_paper) -> dict:
    done = [o for o in outcomes if o is not None]
    acc = [o for o in done if o.accepted]
    n = len(outcomes)
    t_acc = np.array([o.total_time_s for o in acc])
    pl = np.array([o.metrics["ee_path_length_m"] for o in acc]) * 100
    rot = np.array([o.metrics["ee_rotation_deg"] for o in acc])
    smooth = [is_smooth_paper(o.metrics["sparc_joint"], o.metrics["sparc_ee"]) for o in acc]
    wall = float(np.sum(walls))
    modes = Counter(c for o in done for c in o.error_codes)
    crashed = n - len(done)

    def ms(a):
        return [float(a.mean()), float(a.std())] if a.size else [float("nan"), float("nan")]

    return {
        "trajectories": n,
        "accepted": len(acc),
        "success_pct": 100.0 * len(acc) / n if n else float("nan"),
        "time_per_accepted_median_s": float(np.median(t_acc)) if t_acc.size else float("nan"),
        "time_per_accepted_p95_s": float(np.percentile(t_acc, 95)) if t_acc.size else float("nan"),
        "wall_s": wall,
        "wall_per_accepted_s": wall / len(acc) if acc else float("nan"),
        "accepted_per_core_hour": 3600.0 * len(acc) / wall if wall > 0 else float("nan"),
        "smooth_pct_paper": 100.0 * float(np.mean(smooth)) if smooth else float("nan"),
        "sparc_joint_median": float(np.median([o.metrics["sparc_joint"] for o in acc])) if acc else float("nan"),
        "sparc_ee_median": float(np.median([o.metrics["sparc_ee"] for o in acc])) if acc else float("nan"),
        "failure_modes": dict(sorted(modes.items())),
        "crashed": crashed,
        "ee_path_length_cm": ms(pl),
        "ee_rotation_deg": ms(rot),
    }


def budget_sweep(problems: dict[str, list], budgets: list[float], per_type: int, seed: int, paper_budget: float) -> list[dict]:
    """Global expert: mean EE / joint path length of accepted forward trajectories vs AIT* budget."""
    import dataclasses

    from experts.global_expert.config import GlobalExpertConfig
    from experts.registry import get_expert

    subset = [p for pairs in problems.values() for p in pairs[:per_type]]
    out = []
    configs = [(b, GlobalExpertConfig().with_budget(b)) for b in budgets]
    if paper_budget > 0:  # paper-style: ≥ 15 s once solved (scaled when smaller), ≤ 20 s, convergence
        paper = GlobalExpertConfig().with_budget(paper_budget)
        paper = dataclasses.replace(paper, min_time_s=0.75 * paper_budget, convergence_patience_s=0.1 * paper_budget)
        configs.append((f"paper {paper_budget:g}", paper))
    for label, cfg in configs:
        expert = get_expert("global", cfg)
        ee, joint, plan_t, acc = [], [], [], 0
        for i, pair in enumerate(subset):
            fwd, _ = expert.solve_pair(pair, np.random.default_rng([seed, i]))
            plan_t.append(fwd.plan_time_s)
            if fwd.accepted:
                acc += 1
                ee.append(fwd.metrics["ee_path_length_m"])
                joint.append(float(np.abs(np.diff(fwd.trajectory, axis=0)).sum()))
        out.append({
            "budget": label, "problems": len(subset), "accepted": acc,
            "ee_path_length_cm_mean": 100 * float(np.mean(ee)) if ee else float("nan"),
            "joint_path_length_rad_mean": float(np.mean(joint)) if joint else float("nan"),
            "plan_time_mean_s": float(np.mean(plan_t)),
        })
        print(f"  budget {label}: {out[-1]}", file=sys.stderr)
    return out


def markdown(results: dict) -> str:
    lines = []
    for name, rows in results["experts"].items():
        lines += [f"### {name} expert", "",
                  "| scene type | traj | success % | s / accepted (median, p95) | accepted / core-h | smooth % (paper) | EE path cm | EE rotation ° | failure modes |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for st, r in rows.items():
            modes = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items()) or "-"
            lines.append(
                f"| {st} | {r['trajectories']} | {r['success_pct']:.1f} | {r['time_per_accepted_median_s']:.3f}, {r['time_per_accepted_p95_s']:.3f} | "
                f"{r['accepted_per_core_hour']:.0f} | {r['smooth_pct_paper']:.1f} | {r['ee_path_length_cm'][0]:.0f} ± {r['ee_path_length_cm'][1]:.0f} | "
                f"{r['ee_rotation_deg'][0]:.0f} ± {r['ee_rotation_deg'][1]:.0f} | {modes} |"
            )
        p = PAPER[name]
        lines += ["", f"Paper ({name}): EE path {p['ee_path_length_cm']} cm, rotation {p['ee_rotation_deg']}°, smooth % (cubby) {p['smooth_pct_cubby']}, {p['s_per_problem']} s per problem.", ""]
    if results.get("budget_sweep"):
        lines += ["### Global expert: path length vs AIT* budget", "", "| budget s | accepted / problems | EE path cm (mean) | joint path rad (mean) | plan s (mean) |", "|---|---|---|---|---|"]
        for r in results["budget_sweep"]:
            lines.append(f"| {r['budget']} | {r['accepted']}/{r['problems']} | {r['ee_path_length_cm_mean']:.1f} | {r['joint_path_length_rad_mean']:.2f} | {r['plan_time_mean_s']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    parser.add_argument("--per-type", type=int, default=50, help="problem pairs per scene type (2 trajectories each)")
    parser.add_argument("--pairs-per-scene", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="4 pairs per type, a short budget sweep")
    parser.add_argument("--budget", type=float, default=None, help="planner budget of both experts [s] (default: their configs)")
    parser.add_argument("--sweep", default="0.25,0.5,1,2,5", help="global budgets for the path-length sweep ('' = none)")
    parser.add_argument("--sweep-per-type", type=int, default=5)
    parser.add_argument("--paper-budget", type=float, default=None, help="paper-style budget in the sweep [s] (default 20, --quick 3; 0 = skip)")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--job-seed", type=int, default=1000)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "experts.json"))
    args = parser.parse_args(argv)
    if args.quick:
        args.per_type, args.sweep, args.sweep_per_type = 4, "0.25,1", 1
        args.paper_budget = 3.0 if args.paper_budget is None else args.paper_budget
    if args.paper_budget is None:
        args.paper_budget = 20.0
    from experts.registry import make_config, with_budget

    t0 = time.perf_counter()
    problems = build_problem_set(args.per_type, args.job_seed, args.pairs_per_scene)
    scene_s = time.perf_counter() - t0
    print(f"problem set: {sum(map(len, problems.values()))} pairs in {scene_s:.1f} s", file=sys.stderr)
    names = ("global", "hybrid") if args.expert == "both" else (args.expert,)
    results = {"args": vars(args), "load_avg": os.getloadavg(), "cpu_count": os.cpu_count(),
               "problem_set_s": scene_s, "experts": {}}
    for name in names:
        cfg = make_config(name)
        if args.budget is not None:
            cfg = with_budget(cfg, args.budget)
        results["experts"][name] = run_expert(name, cfg, problems, args.seed)
        print(f"{name} done", file=sys.stderr)
    budgets = [float(b) for b in args.sweep.split(",") if b.strip()]
    if "global" in names and (budgets or args.paper_budget > 0):
        results["budget_sweep"] = budget_sweep(problems, budgets, args.sweep_per_type, args.seed, args.paper_budget)
    results["load_avg_end"] = os.getloadavg()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # OMPL 1.7.0 crashes in interpreter teardown
