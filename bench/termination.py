"""Termination checks per second of the two AIT* planners, to set the iteration budgets.

Runs the Global expert's joint-space AIT* and the Hybrid expert's SE(3) AIT* in ``termination="time"``
mode (the wall-clock rules) on real problems of every scene type and records, per plan, how many
termination checks (calls of the planner's termination condition, the unit of the deterministic
``termination="iterations"`` mode) it made, its wall time, and the checks at its first solution.
The median checks per second converts the time budgets into iteration budgets.

    .venv/bin/python bench/termination.py --per-type 3
    .venv/bin/python bench/termination.py --per-type 3 --compare   # + full solves in both modes

`--compare` also solves every pair with each expert in both modes (same seeds) and reports accepted
trajectories and wall time, so the iteration defaults can be checked against the time defaults.

Writes bench/results/termination.json and prints a markdown table. The rate depends on the machine
and its load (recorded in the JSON).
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

from scenes.registry import SCENE_TYPE_NAMES as SCENE_TYPES  # noqa: E402  (the one registration)


def build_pairs(scene_type: str, count: int, job_seed: int) -> list:
    from scenes.exceptions import ScenesError
    from scenes.generate import generate_scene, make_pairs, scene_rng

    pairs: list = []
    index = 0
    while len(pairs) < count and index < 20 * count + 20:
        rng = scene_rng(job_seed, index)
        try:
            scene = generate_scene(scene_type, None, rng)
            pairs += make_pairs(scene, ("neutral", "task")[index % 2], rng, max_pairs=1, job_seed=job_seed,
                                scene_index=index)
        except ScenesError:
            pass
        index += 1
    return pairs[:count]


def global_plans(pairs, seed: int) -> list[dict]:
    from experts.global_expert.config import GlobalExpertConfig
    from experts.global_expert.expert import GlobalExpert

    c = GlobalExpertConfig(termination="time")
    expert = GlobalExpert(c)
    rows = []
    for i, pair in enumerate(pairs):
        fwd = pair.problem("forward")
        scene = expert._scene(fwd.obstacles)
        goals = np.asarray(fwd.goal.config, dtype=np.float64).reshape(1, 7)
        if expert._start_code(fwd, scene) or not scene.strictly_valid(goals)[0]:
            continue
        goals = expert._with_near_goals(fwd, goals, scene, np.asarray(fwd.start_config, dtype=np.float64))
        planner = expert._planner(scene)
        t0 = time.perf_counter()
        res = planner.plan(fwd.start_config, goals, budget_s=c.planner_budget_s, seed=1000 + seed + i,
                           patience_s=c.convergence_patience_s, epsilon=c.convergence_epsilon, termination="time")
        rows.append({"solved": res.path is not None, "checks": res.iterations, "wall_s": time.perf_counter() - t0,
                     "first_solution_s": res.first_solution_s})
    return rows


def hybrid_plans(pairs, seed: int) -> list[dict]:
    from dataclasses import replace

    from experts.hybrid.config import HybridExpertConfig
    from experts.hybrid.expert import HybridExpert
    from experts.hybrid.gripper import GripperChecker
    from experts.hybrid.se3_planner import plan_se3_result
    from experts.hybrid.expert import _seed_ompl
    from robot.kinematics import eef_pose

    c = HybridExpertConfig()
    pc = replace(c.planner, termination="time")
    expert = HybridExpert(c)
    rows = []
    for i, pair in enumerate(pairs):
        fwd = pair.problem("forward")
        scene = expert._scene(fwd.obstacles)
        start = eef_pose(np.asarray(fwd.start_config, dtype=np.float64))
        goal = expert._goal_pose(fwd)
        a, b = expert._retreat_poses(scene, start), expert._retreat_poses(scene, goal)
        checker = GripperChecker(fwd.obstacles, margin=0.0)
        _seed_ompl(1000 + seed + i)
        t0 = time.perf_counter()
        res = plan_se3_result(a[-1], b[-1], checker.gripper_collision, pc)
        rows.append({"solved": res.poses is not None, "checks": res.iterations, "wall_s": time.perf_counter() - t0})
    return rows


def compare_modes(name: str, pairs, seed: int) -> dict:
    """Accepted and wall time of full solve_pair calls with termination="time" vs "iterations"."""
    from dataclasses import replace

    from experts.registry import get_expert, make_config

    out = {}
    for mode in ("time", "iterations"):
        config = make_config(name, None)
        config = replace(config, termination=mode) if name == "global" else replace(
            config, planner=replace(config.planner, termination=mode))
        expert = get_expert(name, config)
        accepted, wall = 0, 0.0
        for i, pair in enumerate(pairs):
            t0 = time.perf_counter()
            outcomes = expert.solve_pair(pair, np.random.default_rng([seed, i]))
            wall += time.perf_counter() - t0
            accepted += sum(o.accepted for o in outcomes)
        out[mode] = {"accepted": accepted, "trajectories": 2 * len(pairs), "wall_s": wall}
    return out


def summarize(rows: list[dict]) -> dict:
    if not rows:
        return {"plans": 0}
    checks = np.array([r["checks"] for r in rows], dtype=float)
    wall = np.array([r["wall_s"] for r in rows])
    return {"plans": len(rows), "solved": int(sum(r["solved"] for r in rows)),
            "checks_median": float(np.median(checks)), "checks_max": float(checks.max()),
            "wall_median_s": float(np.median(wall)), "checks_per_s": float(checks.sum() / wall.sum())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-type", type=int, default=3)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    parser.add_argument("--compare", action="store_true", help="also full solves in both termination modes")
    parser.add_argument("--out", default=str(_HERE / "results" / "termination.json"))
    args = parser.parse_args(argv)
    from experts.hybrid.expert import HybridExpert

    HybridExpert().warmup()
    result = {"load": os.getloadavg(), "cpus": os.cpu_count(), "per_type": args.per_type, "rows": {}}
    table = ["| expert | scene type | plans | solved | median checks | max checks | median wall [s] | checks/s |",
             "|---|---|---|---|---|---|---|---|"]
    compare = ["| expert | scene type | accepted (time) | wall [s] (time) | accepted (iterations) | wall [s] (iterations) |",
               "|---|---|---|---|---|---|"]
    for t_i, scene_type in enumerate(SCENE_TYPES):
        pairs = build_pairs(scene_type, args.per_type, args.seed + t_i)
        for name, fn in (("global", global_plans), ("hybrid", hybrid_plans)):
            if args.expert not in (name, "both"):
                continue
            rows = fn(pairs, args.seed)
            s = summarize(rows)
            result["rows"][f"{name}/{scene_type}"] = {"summary": s, "plans": rows}
            if s["plans"]:
                table.append(f"| {name} | {scene_type} | {s['plans']} | {s['solved']} | {s['checks_median']:.0f} | "
                             f"{s['checks_max']:.0f} | {s['wall_median_s']:.2f} | {s['checks_per_s']:.0f} |")
            print(table[-1], file=sys.stderr, flush=True)
            if args.compare:
                cmp = compare_modes(name, pairs, args.seed)
                result["rows"][f"{name}/{scene_type}"]["compare"] = cmp
                compare.append(f"| {name} | {scene_type} | {cmp['time']['accepted']}/{cmp['time']['trajectories']} | "
                               f"{cmp['time']['wall_s']:.2f} | {cmp['iterations']['accepted']}/"
                               f"{cmp['iterations']['trajectories']} | {cmp['iterations']['wall_s']:.2f} |")
                print(compare[-1], file=sys.stderr, flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print("\n".join(table))
    if args.compare:
        print("\n" + "\n".join(compare))
    print(f"\nload {result['load'][0]:.1f} on {result['cpus']} CPUs; written {args.out}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
