"""Scene and problem generation throughput, per core, per scene type; rejected shares and why.

    .venv/bin/python bench/scenes.py                      # defaults: 300 scenes, 12 builds per case
    .venv/bin/python bench/scenes.py --scenes 1000 --builds 40 --out bench/results/scenes.json

Two measurements, single process (one core):
- geometry: `generate_scene` alone, N seeds per type -> scenes/s and the share rejected by reason;
- problems: `build_problems` (scene + candidates with collision-free IK, sphere screening and the
  pybullet + FCL ensemble check, 7 candidates per set, retries of rejected scenes) for M scene
  indices per (type, problem type) -> accepted scenes/s, valid pairs/s (each pair is 2 problems,
  forward and backward), seconds per pair, and the rejected attempts by reason.
Writes a JSON file and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenes import SCENE_TYPES, ProblemMix, SceneRejected, build_problems, generate_scene  # noqa: E402


def bench_geometry(scene_type: str, n: int) -> dict:
    reasons: Counter = Counter()
    t0 = time.perf_counter()
    for seed in range(n):
        try:
            generate_scene(scene_type, None, np.random.default_rng(seed))
        except SceneRejected as exc:
            reasons[exc.reason] += 1
    dt = time.perf_counter() - t0
    return {
        "scenes": n,
        "seconds": dt,
        "scenes_per_s": n / dt,
        "rejected_share": sum(reasons.values()) / n,
        "rejected": dict(reasons),
    }


def bench_problems(scene_type: str, problem_type: str, m: int, seed: int, per_set: int) -> dict:
    mix = ProblemMix.only(scene_type, problem_type)
    attempts: Counter = Counter()
    pairs = accepted = gave_up = 0
    t0 = time.perf_counter()
    for k in range(m):
        try:
            scene, _, ps = build_problems(seed, k, mix, candidates_per_set=per_set)
        except SceneRejected as exc:
            gave_up += 1
            attempts.update(exc.attempts)
            continue
        accepted += 1
        pairs += len(ps)
        attempts.update(scene.params["rejected_attempts"])
    dt = time.perf_counter() - t0
    tried = accepted + sum(attempts.values())  # every attempt is a generated scene
    return {
        "scene_indices": m,
        "accepted_scenes": accepted,
        "gave_up": gave_up,
        "pairs": pairs,
        "problems": 2 * pairs,
        "seconds": dt,
        "accepted_scenes_per_s": accepted / dt,
        "pairs_per_s": pairs / dt,
        "problems_per_s": 2 * pairs / dt,
        "seconds_per_pair": dt / pairs if pairs else None,
        "attempts_per_accepted_scene": tried / accepted if accepted else None,
        "rejected_attempts": dict(attempts),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=300, help="geometry-only scenes per type")
    ap.add_argument("--builds", type=int, default=12, help="build_problems calls per (type, problem type)")
    ap.add_argument("--per-set", type=int, default=7, help="candidates per set")
    ap.add_argument("--seed", type=int, default=0, help="job seed of the builds")
    ap.add_argument("--types", default=",".join(SCENE_TYPES), help="comma-separated scene types")
    ap.add_argument("--out", default="bench/results/scenes.json")
    args = ap.parse_args(argv)
    types = [t for t in args.types.split(",") if t]
    # warm up numba kernels and the pybullet client outside the timings
    build_problems(999, 0, ProblemMix.only("cubby", "task"), candidates_per_set=2, max_pairs=1)
    result = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
                    "load_avg_at_start": os.getloadavg()},
        "args": vars(args),
        "geometry": {t: bench_geometry(t, args.scenes) for t in types},
        "problems": {f"{t}/{p}": bench_problems(t, p, args.builds, args.seed, args.per_set)
                     for t in types for p in ("neutral", "task")},
    }
    result["machine"]["load_avg_at_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"| scene type | geometry scenes/s | geometry rejected (share, why) |")
    print("|---|---|---|")
    for t, g in result["geometry"].items():
        why = ", ".join(f"{k} {v / g['scenes']:.1%}" for k, v in sorted(g["rejected"].items())) or "-"
        print(f"| {t} | {g['scenes_per_s']:.0f} | {g['rejected_share']:.1%} ({why}) |")
    print()
    print("| case | accepted scenes/s | valid pairs/s (problems/s) | s per pair | attempts per scene | rejected attempts |")
    print("|---|---|---|---|---|---|")
    for c, r in result["problems"].items():
        why = ", ".join(f"{k} {v}" for k, v in sorted(r["rejected_attempts"].items())) or "-"
        spp = f"{r['seconds_per_pair']:.3f}" if r["seconds_per_pair"] else "-"
        aps = f"{r['attempts_per_accepted_scene']:.2f}" if r["attempts_per_accepted_scene"] else "-"
        print(f"| {c} | {r['accepted_scenes_per_s']:.2f} | {r['pairs_per_s']:.1f} ({r['problems_per_s']:.1f}) | {spp} | {aps} | {why} |")
    print(f"\nload average start {result['machine']['load_avg_at_start']}, end {result['machine']['load_avg_at_end']}; wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
