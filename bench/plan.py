"""`mpigen plan` benchmark: solved %, median and p95 time per problem, per expert and scene type.

Exports problems from our own scenes (forward direction of generated pairs, goal as a
configuration) to a problem file per scene type, then runs the plan command's solver on them
in-process (one core).

    .venv/bin/python bench/plan.py --per-type 100 --expert both
    .venv/bin/python bench/plan.py --quick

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


def export(per_type: int, job_seed: int, out_dir: Path, goal_as: str) -> dict[str, Path]:
    from experts.problem_file import problem_to_dict, write_problems
    from scenes.exceptions import ScenesError
    from scenes.generate import generate_scene, make_pairs, scene_rng

    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for t_i, st in enumerate(SCENE_TYPES):
        entries, index = [], 0
        while len(entries) < per_type and index < 20 * per_type + 20:
            rng = scene_rng(job_seed + t_i, index)
            try:
                scene = generate_scene(st, None, rng)
                for pair in make_pairs(scene, ("neutral", "task")[index % 2], rng, max_pairs=2, job_seed=job_seed + t_i, scene_index=index):
                    entries.append(problem_to_dict(pair.problem("forward"), f"{st}-{index}-{pair.pair_index}", goal_as))
            except ScenesError:
                pass
            index += 1
        files[st] = out_dir / f"{st}.json"
        write_problems(files[st], entries[:per_type])
    return files


def main(argv=None) -> int:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    parser.add_argument("--per-type", type=int, default=100)
    parser.add_argument("--quick", action="store_true", help="5 problems per type")
    parser.add_argument("--budget", type=float, default=None)
    parser.add_argument("--goal-as", choices=("config", "pose"), default="config")
    parser.add_argument("--job-seed", type=int, default=2000)
    parser.add_argument("--out", default=str(_HERE / "results" / "plan.json"))
    args = parser.parse_args(argv)
    if args.quick:
        args.per_type = 5
    from experts.commands.plan import _problem_seeds, solve_one, summarize
    from experts.problem_file import load_problems

    files = export(args.per_type, args.job_seed, Path(args.out).parent / "plan_problems", args.goal_as)
    experts = ("global", "hybrid") if args.expert == "both" else (args.expert,)
    results = {"args": vars(args), "load_avg": os.getloadavg(), "rows": []}
    for name in experts:
        for st, f in files.items():
            problems = load_problems(f)
            seeds = _problem_seeds(0, len(problems))
            t0 = time.perf_counter()
            entries = [solve_one(p, name, args.budget, s) for p, s in zip(problems, seeds)]
            s = summarize(entries)
            s.update(expert=name, scene_type=st, wall_s=time.perf_counter() - t0)
            results["rows"].append(s)
            print(f"{name} {st}: {s}", file=sys.stderr)
    results["load_avg_end"] = os.getloadavg()
    Path(args.out).write_text(json.dumps(results, indent=1))
    print("| expert | scene type | problems | solved % | median s | p95 s | failure modes |")
    print("|---|---|---|---|---|---|---|")
    for r in results["rows"]:
        modes = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items()) or "-"
        print(f"| {r['expert']} | {r['scene_type']} | {r['problems']} | {r['solved_pct']:.1f} | {r['median_time_s']:.3f} | {r['p95_time_s']:.3f} | {modes} |")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # OMPL 1.7.0 crashes in interpreter teardown
