"""The compiled collision and fabric kernels on dresser scenes (the Hybrid's slowest scene type):
time per call and a digest of every output, so two revisions can be compared for speed and bit identity.

    PYTHONPATH=$PWD .venv/bin/python bench/kernels.py                 # this checkout
    PYTHONPATH=/tmp/A .venv/bin/python bench/kernels.py --out /tmp/A.json   # a worktree of another revision

The scenes are the first `--scenes` dresser scenes of the paper mix on the fidelity seed (424242,
`scenes.generate.build_problems`, 2 pairs a scene). Per scene, CPU time (best of `--reps`):

- ``fabric``: :meth:`experts.hybrid.fabric.FabricController.rollout` from each pair's start to its
  target pose (one waypoint, posture on the start), per integration step;
- ``sphere_capped`` / ``free`` / ``in_collision`` / ``min_distance``: robot.collision.spheres.SphereChecker's
  ``sphere_distances(cap=0.1)`` (the motion certificate's sphere stage), ``free`` (the fused check
  of the planners' validity callbacks: limits, self and environment), ``in_collision`` and
  ``min_distance``, per configuration, over the rollouts' configurations;
- ``gripper``: experts.hybrid.gripper.GripperChecker.clearance (the SE(3) planner's check), per pose,
  over the rollouts' hand poses.

``digest`` is a blake2b of every output array (paths, distances, flags): equal digests across
revisions mean bit-identical results. Writes bench/results/kernels.json (with the load average).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]  # `experts` is the package


def _dresser_pairs(seed: int, scenes: int):
    from datagen.config import load_job_config
    from scenes.exceptions import SceneRejected
    from scenes.generate import build_problems

    job = load_job_config(str(_HERE.parent / "configs" / "paper.yaml"))
    sc = job.scenes
    mix, scene_configs, cand = sc.problem_mix(), sc.scene_configs(), sc.candidate_config()
    out = []
    for index in range(10_000):
        try:
            scene, _, pairs = build_problems(seed, index, mix, scene_configs, sc.candidates_per_set, 2,
                                             candidate_config=cand)
        except SceneRejected:
            continue
        if scene.scene_type == "dresser":
            out.append(pairs)
            if len(out) == scenes:
                return out
    return out


def _best(fn, reps: int) -> tuple[float, object]:
    value, best = fn(), np.inf
    for _ in range(reps):
        c0 = time.process_time()
        value = fn()
        best = min(best, time.process_time() - c0)
    return best, value


def measure(seed: int, scenes: int, reps: int) -> dict:
    from experts.hybrid.config import FabricConfig
    from experts.hybrid.fabric import FabricController
    from experts.hybrid.gripper import GripperChecker
    from robot.collision import _kernels as K
    from robot.collision.spheres import SphereChecker
    from robot.constants import REAL_JOINT_LIMITS
    from robot.kinematics import eef_pose

    digest = hashlib.blake2b(digest_size=16)
    rows = []
    for pairs in _dresser_pairs(seed, scenes):
        obstacles = pairs[0].obstacles
        fabric = FabricController(obstacles, FabricConfig())
        starts = [np.asarray(p.start.config, dtype=np.float64) for p in pairs]
        goals = [np.asarray(p.goal.pose, dtype=np.float64) for p in pairs]

        def rollouts():
            return [fabric.rollout(q0, goal[None], posture_config=q0) for q0, goal in zip(starts, goals)]

        t_fab, results = _best(rollouts, reps)
        steps = sum(r.steps for r in results)
        q = np.ascontiguousarray(np.concatenate([r.path for r in results]))
        poses = np.ascontiguousarray(eef_pose(q))
        spheres = SphereChecker(obstacles)
        gripper = GripperChecker(obstacles, margin=0.0)
        timed = {}
        outputs = [r.path for r in results]
        # the certificate's kernel itself: SphereChecker.sphere_distances(cap=) memoises rows per checker
        capped_args = (spheres.model.radii, *spheres._groups, *spheres._prims, 0.1)
        low, high = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 0]), np.ascontiguousarray(REAL_JOINT_LIMITS[:, 1])
        for name, fn in (("sphere_capped", lambda: K.sphere_distance_capped(spheres._centres(q), *capped_args)),
                         ("free", lambda: spheres.free(q, low, high)),
                         ("in_collision", lambda: spheres.in_collision(q)),
                         ("min_distance", lambda: spheres.min_distance(q)),
                         ("gripper", lambda: gripper.clearance(poses))):
            t, value = _best(fn, reps)
            timed[name] = t / q.shape[0] * 1e6
            outputs.append(np.asarray(value))
        for a in outputs:
            digest.update(np.ascontiguousarray(a).tobytes())
        rows.append({"scene_index": pairs[0].scene_index, "obstacles": len(obstacles), "rollouts": len(results),
                     "steps": steps, "configurations": q.shape[0], "fabric_us_per_step": t_fab / steps * 1e6,
                     **{f"{k}_us": v for k, v in timed.items()}})
    keys = [k for k in rows[0] if k.endswith("_us") or k.endswith("_per_step")] if rows else []
    mean = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    return {"scenes": rows, "mean": mean, "digest": digest.hexdigest()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=424242, help="job seed of the scenes (the fidelity seed)")
    ap.add_argument("--scenes", type=int, default=4, help="dresser scenes")
    ap.add_argument("--reps", type=int, default=3, help="timed repetitions (best kept) after one warm call")
    ap.add_argument("--out", type=Path, default=_HERE / "results" / "kernels.json")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()
    result = measure(args.seed, args.scenes, args.reps)
    result.update({"args": {k: str(v) for k, v in vars(args).items()}, "load_avg": [load0, os.getloadavg()],
                   "python_path": os.environ.get("PYTHONPATH", "")})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print("| kernel | mean over scenes |\n|---|---|")
    for k, v in result["mean"].items():
        print(f"| {k} | {v:.2f} µs |")
    print(f"digest {result['digest']}; {args.out}")
    sys.stdout.flush()
    os._exit(0)  # OMPL may be imported by the experts' modules: its teardown crashes (known defect)


if __name__ == "__main__":
    raise SystemExit(main())
