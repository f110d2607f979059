"""The Global expert with AIT* in a C++-made joint space against a Python-made one (experts/ompl_spaces.py).

A state space constructed from Python is a boost.python wrapper whose every virtual call (AIT*'s
`distance`, millions a plan) first looks for a Python override; experts.ompl_spaces builds the
same C++ class from C++. This bench solves the same paper-mix pairs (configs/paper.yaml's mix and
Global config, the held-out fidelity seed) with both, alternating pair by pair in one process so
both meet the same machine state, and reports the solve CPU of each and whether every outcome is
the same (accepted flag, error codes, trajectory bytes).

    .venv/bin/python bench/ompl_spaces.py                    # 120 pairs (240 directions)
    .venv/bin/python bench/ompl_spaces.py --pairs 40 --seed 5150

Writes bench/results/ompl_spaces.json (or --out) and prints a markdown table. Single process,
ends through os._exit (OMPL 1.7.0's teardown crash).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
REPO = _HERE.parent


def _pairs(seed: int, count: int):
    """The first `count` (scene index, scene type, pair) of the paper mix on `seed`, 2 pairs a scene."""
    from datagen.config import load_job_config
    from scenes.exceptions import SceneRejected
    from scenes.generate import build_problems

    sc = load_job_config(REPO / "configs" / "paper.yaml").scenes
    out, scene_index = [], 0
    while len(out) < count:
        try:
            scene, _, pairs = build_problems(seed, scene_index, sc.problem_mix(), sc.scene_configs(),
                                             sc.candidates_per_set, 2, candidate_config=sc.candidate_config())
        except SceneRejected:
            scene_index += 1
            continue
        out += [(scene_index, scene.scene_type, p) for p in pairs]
        scene_index += 1
    return out[:count]


def _signature(outcome) -> tuple:
    traj = outcome.trajectory
    return (bool(outcome.accepted), tuple(outcome.error_codes), None if traj is None else np.asarray(traj).tobytes())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=120, help="paper-mix pairs, each solved both ways by both")
    p.add_argument("--seed", type=int, default=424242, help="job seed of the pairs (the fidelity bench's)")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "ompl_spaces.json"))
    args = p.parse_args(argv)
    if args.pairs < 1:
        print("--pairs must be >= 1", file=sys.stderr)
        return 2

    import experts.global_expert.ompl_joint as ompl_joint
    from datagen.config import load_job_config
    from experts.ompl_spaces import python_made_real_vector_space
    from datagen.sharding import expert_rng
    from experts.registry import get_expert

    job = load_job_config(REPO / "configs" / "paper.yaml")
    expert = get_expert("global", job.expert_config("global"))
    expert.warmup()
    made_in_cpp = ompl_joint.real_vector_space
    builders = {"python_made": python_made_real_vector_space, "cpp_made": made_in_cpp}
    cpu = {k: {} for k in builders}
    same, load0 = 0, os.getloadavg()
    pairs = _pairs(args.seed, args.pairs)
    for n, (scene_index, scene_type, pair) in enumerate(pairs):
        sigs = {}
        for k in (builders if n % 2 == 0 else reversed(list(builders))):  # alternate who goes first
            ompl_joint.real_vector_space = builders[k]
            t0 = time.process_time()
            fwd, bwd = expert.solve_pair(pair, expert_rng(args.seed, scene_index, pair.pair_index, "global"))
            cpu[k].setdefault(scene_type, []).append(time.process_time() - t0)
            sigs[k] = (_signature(fwd), _signature(bwd))
        same += sigs["python_made"] == sigs["cpp_made"]
    ompl_joint.real_vector_space = made_in_cpp
    total = {k: float(sum(sum(v) for v in cpu[k].values())) for k in cpu}
    per_type = {t: {k: float(sum(cpu[k][t])) for k in cpu} for t in cpu["cpp_made"]}
    result = {"pairs": len(pairs), "seed": args.seed, "identical_pairs": same, "solve_cpu_s": total,
              "speedup": total["python_made"] / max(1e-12, total["cpp_made"]), "solve_cpu_s_per_type": per_type,
              "load_avg_before": load0, "load_avg_after": os.getloadavg()}
    print("| joint space | solve CPU s (" + f"{len(pairs)} pairs, both directions) | per type: "
          + " / ".join(per_type) + " |")
    print("|---|---|---|")
    for k in builders:
        print(f"| {k} | {total[k]:.1f} | " + " / ".join(f"{per_type[t][k]:.1f}" for t in per_type) + " |")
    print(f"\nidentical outcomes (accepted, codes, trajectory bytes): {same} of {len(pairs)} pairs; "
          f"speed-up {result['speedup']:.2f}x; load {load0[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    sys.stdout.flush()
    os._exit(0 if same == len(pairs) else 1)


if __name__ == "__main__":
    main()
