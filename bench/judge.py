"""Rollout judging, one trajectory at a time vs batched per scene, on an untrained policy's rollouts.

The untrained ``tiny`` policy (seed 0) is rolled out closed-loop (≤ 150 steps, batches of 128, the
paper's clouds, 1 torch thread) on the first N test problems of a dataset, once and timed; then the
same rollouts are judged by :func:`training.rollout.evaluate_trajectory` per trajectory (what
``evaluate_split`` did before issue 15: ``experts.verify.verify`` each) and by
:func:`training.rollout.evaluate_scene` (``experts.verify.verify_batch`` per scene), both timed, and
the rows compared. Evaluating N problems before = rollout + per-trajectory judging; after =
rollout + batched judging.

    python bench/judge.py --data runs/learn-cpu/data-seed0 --problems 400

One JSON line last (also written to ``--results``, default bench/results/judge.json), with the load
average after each part.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# bench/robot.py would shadow the `robot` package: drop this folder from the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]


def _scenes(problems, paths):
    """(obstacles, paths, targets, volumes) of every scene of the evaluated problems."""
    import numpy as np

    from robot.primitives import Obstacles
    from schemas.reader import trajectory_volumes
    from training.stream import PRIMITIVE_KEYS

    out = []
    for part, got in zip(problems, paths):
        for scene in np.unique(part.scene_row):
            idx = np.flatnonzero(part.scene_row == scene)
            obstacles = Obstacles.from_arrays(*(part.primitives[k][scene] for k in PRIMITIVE_KEYS))
            out.append((obstacles, [got[i] for i in idx], part.targets[idx],
                        [trajectory_volumes(part.volumes, int(i)) for i in idx]))
    return out


def _judge(scenes, checkers, batched: bool) -> list[dict]:
    from training.rollout import evaluate_scene, evaluate_trajectory

    rows: list[dict] = []
    for obstacles, paths, targets, volumes in scenes:
        checkers.set_obstacles(obstacles)
        if batched:
            rows += evaluate_scene(paths, targets, checkers, volumes=volumes)
        else:
            rows += [evaluate_trajectory(p, t, checkers, volume=v, negative_volumes=n)
                     for p, t, (v, n) in zip(paths, targets, volumes)]
    return rows


def _same(a: list[dict], b: list[dict]) -> bool:
    def eq(x, y):
        return x == y or (isinstance(x, float) and isinstance(y, float) and x != x and y != y)

    return len(a) == len(b) and all(r.keys() == s.keys() and all(eq(r[k], s[k]) for k in r) for r, s in zip(a, b))


def run(data: str, problems: int, seed: int = 0) -> dict:
    """Roll out, judge both ways, compare: the result dict."""
    import numpy as np
    import torch

    from training.model import MotionPolicyNetwork, policy_config
    from training.pointcloud import PointCloudSampler
    from training.rollout import RolloutConfig, SceneCheckers, _policy_paths, load_split_problems, summarize

    torch.set_num_threads(1)
    res = {"bench": "judge", "data": data, "load_average_start": list(os.getloadavg())}
    split = load_split_problems(data, "test", limit=problems)
    torch.manual_seed(seed)
    model = MotionPolicyNetwork(policy_config("tiny"))
    rng, sampler, config = np.random.default_rng(seed), PointCloudSampler(), RolloutConfig()
    t0 = time.perf_counter()
    paths = [_policy_paths(model, part, 128, sampler, config, rng, "cpu")[0] for part in split]
    res.update(rollout_seconds=time.perf_counter() - t0, load_after_rollout=list(os.getloadavg()))
    scenes = _scenes(split, paths)
    checkers = SceneCheckers(scenes[0][0])
    _judge(scenes[:1], checkers, True)  # numba compilation and the mesh ensemble, outside the timings
    rows = {}
    for name, batched in (("batched", True), ("per_trajectory", False)):
        t0 = time.perf_counter()
        rows[name] = _judge(scenes, checkers, batched)
        res.update({f"judge_{name}_seconds": time.perf_counter() - t0, f"load_after_{name}": list(os.getloadavg())})
    checkers.close()
    res["rows_identical"] = _same(rows["batched"], rows["per_trajectory"])
    res["before_seconds"] = res["rollout_seconds"] + res["judge_per_trajectory_seconds"]
    res["after_seconds"] = res["rollout_seconds"] + res["judge_batched_seconds"]
    summary = summarize(rows["batched"])
    res.update({k: summary[k] for k in ("problems", "success_pct", "env_collision_pct", "self_collision_pct",
                                        "position_error_cm_median", "mean_steps")})
    return res


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset whose test split is rolled out")
    parser.add_argument("--problems", type=int, default=400, help="test problems (default 400)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights and the rollout's points")
    parser.add_argument("--results", default=os.path.join(_HERE, "results", "judge.json"), help="result JSON")
    args = parser.parse_args(argv)
    res = run(args.data, args.problems, args.seed)
    os.makedirs(os.path.dirname(os.path.abspath(args.results)), exist_ok=True)
    with open(args.results, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res))
    return 0 if res["rows_identical"] else 1


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # ompl may be imported through experts/ (it crashes in interpreter teardown)
