"""cProfile of the Global expert's ``solve_pair`` on bench/experts.py's problem set, CPU-time clock.

    PYTHONPATH=$PWD .venv/bin/python bench/profile_global.py --scene-types cubby tabletop --pairs 8

One warm-up pair (numba caches, the first mesh build) runs before the profiler starts. Prints, per
scene type, the top functions by cumulative and by own CPU time, and writes the figures (with the
load average) to bench/results/profile_global.json. Rows of interest: AIT*'s C++ ``solve`` (own
time of the ``solve`` call), the validity callbacks (``_Scene.is_valid``), the edge validator
(``checkMotion``) and ``_finish`` (shortcut + smoothing + verification).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

from _profiling import bench_experts, stat_rows, watched, write_and_exit  # bench/ (still on sys.path)

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

WATCH = ("solve", "is_valid", "checkMotion", "valid_state", "_finish", "_near_ik", "shortcut", "smooth_path",
         "verify_report", "in_collision", "done")


def profile_type(expert, pairs, seed: int, top: int) -> dict:
    """Profile solve_pair over `pairs` (after a warm-up on the first); returns figures + printed tables."""
    rng = np.random.default_rng([seed, 999])
    expert.solve_pair(pairs[0], rng)  # warm-up (not profiled)
    prof = cProfile.Profile(time.process_time)
    accepted, c0 = 0, time.process_time()
    for i, pair in enumerate(pairs):
        rng = np.random.default_rng([seed, i])
        prof.enable()
        fwd, bwd = expert.solve_pair(pair, rng)
        prof.disable()
        accepted += int(fwd.accepted) + int(bwd.accepted)
    cpu = time.process_time() - c0
    stats = pstats.Stats(prof)
    total = max(stats.total_tt, 1e-12)
    rows = stat_rows(stats)
    by_own = sorted(rows, key=lambda r: -r["own_s"])[:top]
    by_cum = sorted(rows, key=lambda r: -r["cum_s"])[:top]
    return {"pairs": len(pairs), "accepted": accepted, "cpu_s": cpu, "profiled_s": total,
            "accepted_per_cpu_hour": 3600 * accepted / cpu if cpu > 0 else float("nan"),
            "watched": watched(rows, WATCH, total), "top_own": by_own, "top_cum": by_cum}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene-types", nargs="+", default=["cubby", "tabletop"])
    ap.add_argument("--pairs", type=int, default=8, help="profiled pairs per scene type (after one warm-up pair)")
    ap.add_argument("--job-seed", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", default=str(_HERE / "results" / "profile_global.json"))
    args = ap.parse_args(argv)
    from experts.registry import get_expert

    problems = bench_experts().build_problem_set(args.pairs, args.job_seed, 1)
    expert = get_expert("global", None)
    if hasattr(expert, "warmup"):
        expert.warmup()
    result = {"load_before": os.getloadavg(), "types": {}}
    for st in args.scene_types:
        r = profile_type(expert, problems[st], args.seed, args.top)
        result["types"][st] = r
        print(f"\n## {st}: {r['accepted']}/{2 * r['pairs']} accepted, {r['cpu_s']:.2f} s CPU, "
              f"{r['accepted_per_cpu_hour']:.0f} per CPU-hour")
        print("| function | calls | cum % | own % |\n|---|---|---|---|")
        for name, w in r["watched"].items():
            print(f"| {w['function']} | {w['calls']} | {w['cum_pct']:.1f} | {w['own_pct']:.1f} |")
        print("\ntop own time:")
        for row in r["top_own"]:
            print(f"  {100 * row['own_s'] / r['profiled_s']:5.1f} %  {row['calls']:8d}  {row['function']}")
    write_and_exit(result, args.out)


if __name__ == "__main__":
    main()
