"""Expert benchmark in the form of the paper's Table 3 (plus Tables 1–2 failure modes).

On a fixed problem set per scene type (job seed, scene indices, pairs per scene all fixed), for
each expert: success rate, time per accepted trajectory (median, p95 of the per-trajectory
total_time_s), accepted trajectories per core-hour (accepted / summed solve wall time, one
process; and accepted / summed process CPU time, which a loaded machine inflates less), the paper's smooth % (both SPARC < −1.6; see experts/metrics.py for why this reads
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

from scenes.registry import SCENE_TYPE_NAMES as SCENE_TYPES  # noqa: E402  (the one registration)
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
    if hasattr(expert, "warmup"):
        expert.warmup()  # numba kernels compiled/loaded before the clock starts
    rows = {}
    for scene_type, pairs in problems.items():
        outcomes, walls, cpus = [], [], []
        for i, pair in enumerate(pairs):
            rng = np.random.default_rng([seed, i])
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                fwd, bwd = expert.solve_pair(pair, rng)
            except Exception as exc:  # noqa: BLE001 - a crash is a result here too
                print(f"{name} {scene_type} pair {i}: {type(exc).__name__}: {exc}", file=sys.stderr)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
                outcomes += [None, None]
                continue
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            outcomes += [fwd, bwd]
        rows[scene_type] = summarize(outcomes, walls, is_smooth_paper, cpus)
        r = rows[scene_type]
        print(f"  {name} {scene_type}: {r['accepted']}/{r['trajectories']} accepted, {r['accepted_per_core_hour']:.0f}/core-h wall, "
              f"{r['accepted_per_cpu_hour']:.0f}/core-h cpu", file=sys.stderr)
    return rows


def summarize(outcomes, walls, is_smooth_paper, cpus=None) -> dict:
    done = [o for o in outcomes if o is not None]
    acc = [o for o in done if o.accepted]
    n = len(outcomes)
    t_acc = np.array([o.total_time_s for o in acc])
    pl = np.array([o.metrics["ee_path_length_m"] for o in acc]) * 100
    rot = np.array([o.metrics["ee_rotation_deg"] for o in acc])
    smooth = [is_smooth_paper(o.metrics["sparc_joint"], o.metrics["sparc_ee"]) for o in acc]
    wall = float(np.sum(walls))
    cpu = float(np.sum(cpus)) if cpus is not None else float("nan")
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
        "cpu_s": cpu,
        "accepted_per_cpu_hour": 3600.0 * len(acc) / cpu if cpu > 0 else float("nan"),
        "smooth_pct_paper": 100.0 * float(np.mean(smooth)) if smooth else float("nan"),
        "sparc_joint_median": float(np.median([o.metrics["sparc_joint"] for o in acc])) if acc else float("nan"),
        "sparc_ee_median": float(np.median([o.metrics["sparc_ee"] for o in acc])) if acc else float("nan"),
        "failure_modes": dict(sorted(modes.items())),
        "crashed": crashed,
        "ee_path_length_cm": ms(pl),
        "ee_rotation_deg": ms(rot),
    }


def budget_sweep(problems: dict[str, list], budgets: list[float], per_type: int, seed: int, paper_budget: float) -> list[dict]:
    """Global expert: EE / joint path length of accepted forward trajectories vs AIT* budget.

    Each budget solves the same forward problems (`per_type` per scene type) with `solve`; the
    means are over all accepted ones and, for a paired comparison, over the problems accepted
    under every budget.
    """
    import dataclasses

    from experts.global_expert.config import GlobalExpertConfig
    from experts.registry import get_expert

    subset = [p.problem("forward") for pairs in problems.values() for p in pairs[:per_type]]
    configs = [(f"{b:g}", GlobalExpertConfig().with_budget(b)) for b in budgets]
    if paper_budget > 0:  # paper-style: ≥ 15 s once solved (scaled when smaller), ≤ 20 s, convergence
        paper = GlobalExpertConfig().with_budget(paper_budget)
        paper = dataclasses.replace(paper, min_time_s=0.75 * paper_budget, convergence_patience_s=0.1 * paper_budget,
                                    time_limit_s=max(paper.time_limit_s, 4 * paper_budget))  # a safety cap, not a budget
        if getattr(paper, "termination", "time") == "iterations":  # the same in termination checks
            paper = dataclasses.replace(paper, min_iterations=int(0.75 * paper.max_iterations),
                                        convergence_patience_iterations=max(1, int(0.1 * paper.max_iterations)))
        configs.append((f"paper {paper_budget:g}", paper))
    per = {}
    for label, cfg in configs:
        expert = get_expert("global", cfg)
        rows = []
        for i, problem in enumerate(subset):
            out = expert.solve(problem, np.random.default_rng([seed, i]))
            rows.append((out.accepted, out.metrics["ee_path_length_m"] if out.accepted else np.nan,
                         float(np.abs(np.diff(out.trajectory, axis=0)).sum()) if out.accepted else np.nan,
                         out.plan_time_s))
        per[label] = np.array(rows, dtype=np.float64)
        print(f"  budget {label}: {int(per[label][:, 0].sum())}/{len(subset)} accepted", file=sys.stderr)
    common = np.all([v[:, 0] > 0 for v in per.values()], axis=0)
    out = []
    for label, v in per.items():
        acc = v[:, 0] > 0
        out.append({
            "budget": label, "problems": len(subset), "accepted": int(acc.sum()), "common": int(common.sum()),
            "ee_path_length_cm_mean": 100 * float(np.nanmean(v[acc, 1])) if acc.any() else float("nan"),
            "joint_path_length_rad_mean": float(np.nanmean(v[acc, 2])) if acc.any() else float("nan"),
            "ee_path_length_cm_common": 100 * float(np.mean(v[common, 1])) if common.any() else float("nan"),
            "joint_path_length_rad_common": float(np.mean(v[common, 2])) if common.any() else float("nan"),
            "plan_time_mean_s": float(np.mean(v[:, 3])),
        })
    return out


def markdown(results: dict) -> str:
    lines = []
    for name, rows in results["experts"].items():
        lines += [f"### {name} expert", "",
                  "| scene type | traj | success % | s / accepted (median, p95) | accepted / core-h (wall, cpu) | smooth % (paper) | EE path cm | EE rotation ° | failure modes |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for st, r in rows.items():
            modes = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items()) or "-"
            lines.append(
                f"| {st} | {r['trajectories']} | {r['success_pct']:.1f} | {r['time_per_accepted_median_s']:.3f}, {r['time_per_accepted_p95_s']:.3f} | "
                f"{r['accepted_per_core_hour']:.0f}, {r.get('accepted_per_cpu_hour', float('nan')):.0f} | {r['smooth_pct_paper']:.1f} | {r['ee_path_length_cm'][0]:.0f} ± {r['ee_path_length_cm'][1]:.0f} | "
                f"{r['ee_rotation_deg'][0]:.0f} ± {r['ee_rotation_deg'][1]:.0f} | {modes} |"
            )
        p = PAPER[name]
        lines += ["", f"Paper ({name}): EE path {p['ee_path_length_cm']} cm, rotation {p['ee_rotation_deg']}°, smooth % (cubby) {p['smooth_pct_cubby']}, {p['s_per_problem']} s per problem.", ""]
    if results.get("budget_sweep"):
        lines += ["### Global expert: path length vs AIT* budget (forward problems)", "",
                  "| budget s | accepted / problems | EE path cm (all accepted) | joint path rad (all) | EE path cm (common) | joint path rad (common) | plan s (mean) |",
                  "|---|---|---|---|---|---|---|"]
        for r in results["budget_sweep"]:
            lines.append(f"| {r['budget']} | {r['accepted']}/{r['problems']} | {r['ee_path_length_cm_mean']:.1f} | {r['joint_path_length_rad_mean']:.2f} | "
                         f"{r['ee_path_length_cm_common']:.1f} | {r['joint_path_length_rad_common']:.2f} | {r['plan_time_mean_s']:.2f} |")
        lines.append(f"(common: the {results['budget_sweep'][0]['common']} problems accepted under every budget)")
    return "\n".join(lines)


def _git_commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=_HERE, check=False).stdout.strip()
    except OSError:
        return ""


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
               "git_commit": _git_commit(),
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
