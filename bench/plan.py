"""`mpigen plan` benchmark: solved %, median and p95 time per problem, per expert and scene type.

Exports problems from our own scenes (forward direction of generated pairs, goal as a
configuration) to a problem file per scene type, then runs the plan command's solver on them
in-process (one core).

    .venv/bin/python bench/plan.py --per-type 100 --expert both
    .venv/bin/python bench/plan.py --quick
    .venv/bin/python bench/plan.py --per-type 10 --expert global --finger-width 0.04 --out bench/results/plan_open.json

``--finger-width W`` writes W (m per finger) into every exported problem, so the problems are
planned and verified with the fingers there, and builds the scenes' candidates at W (the scenes
as an open-finger job makes them: every start and goal free at W); ``--paper-candidates`` builds them
at 0.025 instead (then opening the fingers makes some touch). Each row also reports the subset whose
start and goal are free under the meshes at that width (``free_*``: the problems the plan command's
precheck, limits and the mesh ensemble, lets through). ``failures`` in the JSON lists every
unsolved problem with its codes, reasons, times and the trajectory's minimum clearance.

Writes bench/results/plan.json (and the problem files under bench/results/plan_problems/) and
prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from scenes.registry import SCENE_TYPE_NAMES as SCENE_TYPES  # noqa: E402  (the one registration)


def export(per_type: int, job_seed: int, out_dir: Path, goal_as: str, finger_width: float | None = None,
           candidates_width: float | None = None) -> dict[str, Path]:
    """Problem files (one per scene type) of `per_type` forward problems each; `finger_width` is
    written into every problem, `candidates_width` [m] is the opening the candidates are checked at
    (None: 0.025)."""
    from experts.problem_file import problem_to_dict, write_problems
    from scenes.exceptions import ScenesError
    from scenes.generate import generate_scene, make_pairs, scene_rng

    out_dir.mkdir(parents=True, exist_ok=True)
    width_kw = {} if candidates_width is None else {"finger_width": candidates_width}
    files = {}
    for t_i, st in enumerate(SCENE_TYPES):
        entries, index = [], 0
        while len(entries) < per_type and index < 20 * per_type + 20:
            rng = scene_rng(job_seed + t_i, index)
            try:
                scene = generate_scene(st, None, rng)
                for pair in make_pairs(scene, ("neutral", "task")[index % 2], rng, max_pairs=2, job_seed=job_seed + t_i,
                                       scene_index=index, **width_kw):
                    entries.append(problem_to_dict(pair.problem("forward"), f"{st}-{index}-{pair.pair_index}", goal_as,
                                                   finger_width=finger_width))
            except ScenesError:
                pass
            index += 1
        files[st] = out_dir / f"{st}.json"
        write_problems(files[st], entries[:per_type])
    return files


def _failure(entry: dict, expert: str, scene_type: str) -> dict:
    """One unsolved problem's record in the JSON (no trajectory)."""
    m = entry.get("metrics") or {}
    return {"name": entry["name"], "expert": expert, "scene_type": scene_type, "codes": entry["error_codes"],
            "reasons": [r["message"] for r in entry.get("reasons", ())], "total_time_s": entry["total_time_s"],
            "cpu_s": entry.get("cpu_s"), "min_clearance_m": m.get("min_clearance_m")}


def main(argv=None) -> int:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    parser.add_argument("--per-type", type=int, default=100)
    parser.add_argument("--quick", action="store_true", help="5 problems per type")
    parser.add_argument("--budget", type=float, default=None)
    parser.add_argument("--goal-as", choices=("config", "pose"), default="config")
    parser.add_argument("--job-seed", type=int, default=2000)
    parser.add_argument("--time-limit", type=float, default=None, metavar="S",
                        help="the experts' wall-clock safety cap time_limit_s [s] (default theirs: 10 s); raise it "
                             "on a loaded machine to tell load-induced timeouts from real ones")
    parser.add_argument("--finger-width", type=float, default=None, metavar="M",
                        help="finger opening written into every problem [m per finger, 0-0.04] (default: none, 0.025)")
    parser.add_argument("--paper-candidates", action="store_true",
                        help="with --finger-width: build the scenes' candidates at 0.025 (default: at the width)")
    parser.add_argument("--out", default=str(_HERE / "results" / "plan.json"))
    args = parser.parse_args(argv)
    if args.quick:
        args.per_type = 5
    from experts.commands.plan import _problem_seeds, precheck, solve_one, summarize
    from experts.problem_file import load_problems

    if args.finger_width is not None:
        from robot.kinematics import check_finger_width

        check_finger_width(args.finger_width, "--finger-width")
    cand_w = None if args.finger_width is None or args.paper_candidates else args.finger_width
    tag = "" if args.finger_width is None else f"_fw{args.finger_width:g}" + ("" if cand_w is None else "_cand")
    problem_dir = Path(args.out).parent / f"plan_problems{tag}"
    files = export(args.per_type, args.job_seed, problem_dir, args.goal_as, args.finger_width, cand_w)
    experts = ("global", "hybrid") if args.expert == "both" else (args.expert,)
    results = {"args": vars(args), "load_avg": os.getloadavg(), "rows": [], "failures": []}
    free_entries: dict[str, list] = {name: [] for name in experts}
    for name in experts:
        for st, f in files.items():
            problems = load_problems(f)
            seeds = _problem_seeds(0, len(problems))
            t0 = time.perf_counter()
            entries = []
            for p, seed in zip(problems, seeds):
                c0 = time.process_time()
                override = None if args.time_limit is None else {"time_limit_s": args.time_limit}
                entries.append(solve_one(p, name, args.budget, seed, config=override))
                entries[-1]["cpu_s"] = time.process_time() - c0  # this process's CPU time: robust to load
            cpu = np.array([e["cpu_s"] for e in entries])
            s = summarize(entries)
            s.update(expert=name, scene_type=st, wall_s=time.perf_counter() - t0,
                     median_cpu_s=float(np.median(cpu)), p95_cpu_s=float(np.percentile(cpu, 95)))
            # free under the meshes: the plan command's precheck (limits + mesh ensemble "any") passes;
            # an expert may still refuse such a start or goal (its planning checker is the spheres)
            free = [e for e, p in zip(entries, problems) if not precheck(p)]
            results["failures"] += [_failure(e, name, st) for e in entries if e["status"] != "solved"]
            free_entries[name] += free
            sf = summarize(free)
            sf_cpu = [e["cpu_s"] for e in free]
            s.update(free_problems=sf["problems"], free_solved=sf["solved"], free_solved_pct=sf["solved_pct"],
                     free_median_time_s=sf["median_time_s"], free_p95_time_s=sf["p95_time_s"],
                     free_median_cpu_s=float(np.median(sf_cpu)) if sf_cpu else float("nan"))
            results["rows"].append(s)
            print(f"{name} {st}: {s}", file=sys.stderr)
    results["load_avg_end"] = os.getloadavg()
    results["free_total"] = {}
    for name in experts:
        t = summarize(free_entries[name])
        cpu = [e["cpu_s"] for e in free_entries[name]]
        t.update(median_cpu_s=float(np.median(cpu)) if cpu else float("nan"),
                 p95_cpu_s=float(np.percentile(cpu, 95)) if cpu else float("nan"))
        results["free_total"][name] = t
    Path(args.out).write_text(json.dumps(results, indent=1))
    print("| expert | scene type | problems | solved % | median s | p95 s | median CPU s | failure modes | free start+goal | free solved % | free median s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results["rows"]:
        modes = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items()) or "-"
        print(f"| {r['expert']} | {r['scene_type']} | {r['problems']} | {r['solved_pct']:.1f} | {r['median_time_s']:.3f} | "
              f"{r['p95_time_s']:.3f} | {r['median_cpu_s']:.3f} | {modes} | {r['free_problems']} | {r['free_solved_pct']:.1f} | {r['free_median_time_s']:.3f} |")
    for name, t in results["free_total"].items():
        print(f"{name}, start and goal free under the meshes: solved {t['solved']}/{t['problems']} ({t['solved_pct']:.1f} %), "
              f"median {t['median_time_s']:.3f} s, p95 {t['p95_time_s']:.3f} s (CPU median {t['median_cpu_s']:.3f} s, "
              f"p95 {t['p95_cpu_s']:.3f} s)")
    print(f"load average {results['load_avg']} -> {results['load_avg_end']}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # OMPL 1.7.0 crashes in interpreter teardown
