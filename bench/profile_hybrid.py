"""cProfile of the Hybrid expert's ``solve_pair`` on bench/experts.py's problem set, CPU-time clock.

    PYTHONPATH=$PWD .venv/bin/python bench/profile_hybrid.py --scene-types cubby dresser --pairs 20

bench/experts.py's problems (job seed 1000, 2 pairs a scene, rng seed 7 per pair index), one warm-up
pair (numba caches, the first mesh build) before the profiler starts. Prints, per scene type:

- a table by stage (cumulative CPU share of the functions that make each stage: the SE(3) plan, the
  fabric rollouts, the smoothing, verification, the rescue's joint-space convergence) and of the
  inner calls of interest (AIT*'s validity callback and motion validator, the gripper kernel,
  pybullet's distance queries, the sphere certificate);
- the top functions by own CPU time;
- per-pair CPU (``time.process_time``) split by outcome (both accepted / one / none), and the
  stage wall times of :meth:`HybridExpert.solve_pair_with_timings` summed per outcome class, with
  the rollout count per direction.

Writes everything (with the load average) to bench/results/profile_hybrid.json.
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

# stage -> function names (the row with the largest cumulative time of each name is taken)
STAGES = {
    "plan (SE(3) AIT*)": ("plan_se3_result",),
    "rollout (fabric)": ("rollout",),
    "smoothing": ("_smooth",),
    "verify": ("verify_report",),
    "converge (rescue)": ("_converge",),
}
INNER = ("solve", "valid", "checkMotion", "gripper_collision", "clearance", "getClosestPoints", "certified_env",
         "smooth_path", "certify", "_free", "robot_clearance", "_step_batch", "with_ends")


def _stage_table(rows: list[dict], total: float) -> dict:
    out = {}
    for stage, names in STAGES.items():
        hits = [r for r in rows if r["name"] in names]
        if hits:
            best = max(hits, key=lambda r: r["cum_s"])
            out[stage] = {"calls": best["calls"], "cum_pct": 100 * best["cum_s"] / total, "function": best["function"]}
    return out


def _outcome_class(fwd, bwd) -> str:
    n = int(fwd.accepted) + int(bwd.accepted)
    return ("none accepted", "one accepted", "both accepted")[n]


def profile_type(expert, pairs, seed: int, top: int) -> dict:
    """Profile solve_pair_with_timings over `pairs` (after a warm-up on the first); figures + tables."""
    expert.solve_pair(pairs[0], np.random.default_rng([seed, 0]))  # warm-up (not profiled)
    prof = cProfile.Profile(time.process_time)
    per_pair, classes = [], {}
    for i, pair in enumerate(pairs):
        rng = np.random.default_rng([seed, i])
        c0 = time.process_time()
        prof.enable()
        fwd, bwd, timings = expert.solve_pair_with_timings(pair, rng)
        prof.disable()
        cpu = time.process_time() - c0
        t = timings.as_dict()
        row = {"pair": i, "cpu_s": cpu, "accepted": [bool(fwd.accepted), bool(bwd.accepted)],
               "codes": [list(fwd.error_codes), list(bwd.error_codes)], "plan_s": t["plan_s"],
               "rollout_s": sum(t["rollout_s"]), "smoothing_s": sum(t["smoothing_s"]), "verify_s": sum(t["verify_s"]),
               "rollouts": len(t["rollout_s"])}
        per_pair.append(row)
        k = classes.setdefault(_outcome_class(fwd, bwd), {"pairs": 0, "cpu_s": 0.0, "plan_s": 0.0, "rollout_s": 0.0,
                                                          "smoothing_s": 0.0, "verify_s": 0.0, "rollouts": 0})
        k["pairs"] += 1
        for key in ("cpu_s", "plan_s", "rollout_s", "smoothing_s", "verify_s", "rollouts"):
            k[key] += row[key]
    stats = pstats.Stats(prof)
    total = max(stats.total_tt, 1e-12)
    rows = stat_rows(stats)
    cpu = sum(r["cpu_s"] for r in per_pair)
    accepted = sum(sum(r["accepted"]) for r in per_pair)
    return {"pairs": len(pairs), "accepted": accepted, "cpu_s": cpu, "profiled_s": total,
            "accepted_per_cpu_hour": 3600 * accepted / cpu if cpu > 0 else float("nan"),
            "stages": _stage_table(rows, total), "inner": watched(rows, INNER, total),
            "by_outcome": classes, "per_pair": per_pair,
            "top_own": sorted(rows, key=lambda r: -r["own_s"])[:top]}


def _print(st: str, r: dict) -> None:
    print(f"\n## {st}: {r['accepted']}/{2 * r['pairs']} accepted, {r['cpu_s']:.2f} s CPU (profiled), "
          f"{r['accepted_per_cpu_hour']:.0f} per CPU-hour (profiler overhead included)")
    print("| stage | calls | cum % |\n|---|---|---|")
    for name, w in r["stages"].items():
        print(f"| {name} | {w['calls']} | {w['cum_pct']:.1f} |")
    print("\n| inner call | calls | cum % | own % |\n|---|---|---|---|")
    for name, w in r["inner"].items():
        print(f"| {w['function']} | {w['calls']} | {w['cum_pct']:.1f} | {w['own_pct']:.1f} |")
    print("\n| pairs | n | CPU s | plan s | rollout s | smoothing s | verify s | rollouts / direction |")
    print("|---|---|---|---|---|---|---|---|")
    for name, k in sorted(r["by_outcome"].items()):
        print(f"| {name} | {k['pairs']} | {k['cpu_s']:.2f} | {k['plan_s']:.2f} | {k['rollout_s']:.2f} | "
              f"{k['smoothing_s']:.2f} | {k['verify_s']:.2f} | {k['rollouts'] / (2 * k['pairs']):.1f} |")
    print("\ntop own time:")
    for row in r["top_own"]:
        print(f"  {100 * row['own_s'] / r['profiled_s']:5.1f} %  {row['calls']:8d}  {row['function']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene-types", nargs="+", default=["cubby", "dresser"])
    ap.add_argument("--pairs", type=int, default=20, help="profiled pairs per scene type (the first also warms up)")
    ap.add_argument("--pairs-per-scene", type=int, default=2)
    ap.add_argument("--job-seed", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", default=str(_HERE / "results" / "profile_hybrid.json"))
    args = ap.parse_args(argv)
    from experts.registry import get_expert

    problems = bench_experts().build_problem_set(args.pairs, args.job_seed, args.pairs_per_scene)
    expert = get_expert("hybrid", None)
    expert.warmup()
    result = {"load_before": os.getloadavg(), "types": {}}
    for st in args.scene_types:
        r = profile_type(expert, problems[st], args.seed, args.top)
        result["types"][st] = r
        _print(st, r)
    write_and_exit(result, args.out)


if __name__ == "__main__":
    main()
