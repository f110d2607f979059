"""Hand rotation and posture of expert trajectories on a fixed problem set (issue 14).

Per expert and scene type: success, EE path, hand rotation travelled, rotation beyond the direct
start→end rotation, share turning the hand more than 270°, joint distance start→goal of the
problems, failure modes, accepted per core-hour (wall). The problem set is bench/experts.py's
(`build_problem_set`: job seed, scene indices and pairs fixed), so two code versions can be
compared on the same seeds (the candidates' configurations follow each version's posture rule).

    PYTHONPATH=$PWD .venv/bin/python bench/posture/rotation.py --per-type 6 --expert both --out r.json
    ... --fabric energy_metric=euclidean     # a FabricConfig override (Hybrid)

Writes a JSON result with the machine's load average (os.getloadavg) before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() not in (_HERE, _HERE.parent)]


def _problem_set(per_type: int, job_seed: int, pairs_per_scene: int):
    spec = importlib.util.spec_from_file_location("bench_experts", _HERE.parent / "experts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.build_problem_set(per_type, job_seed, pairs_per_scene)


def hand_rotation(traj: np.ndarray) -> tuple[float, float, float]:
    """(EE path [m], hand rotation travelled [deg], rotation beyond the direct start→end rotation [deg])."""
    from robot.kinematics import eef_pose
    from robot.transforms import rotation_angle

    poses = eef_pose(np.asarray(traj, dtype=np.float64))
    path = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())
    rot = float(np.degrees(rotation_angle(poses[:-1, :3, :3], poses[1:, :3, :3])).sum())
    direct = float(np.degrees(rotation_angle(poses[0, :3, :3], poses[-1, :3, :3])))
    return path, rot, rot - direct


def _ms(a):
    a = np.asarray(a, dtype=np.float64)
    return [float(a.mean()), float(a.std())] if a.size else [float("nan"), float("nan")]


def run(expert_name: str, problems, seed: int, fabric: dict, hybrid: dict | None = None) -> dict:
    from experts.registry import get_expert

    config = None
    if expert_name == "hybrid" and (fabric or hybrid):
        from experts.hybrid.config import HybridExpertConfig

        base = HybridExpertConfig()
        config = dataclasses.replace(base, fabric=dataclasses.replace(base.fabric, **fabric), **(hybrid or {}))
    expert = get_expert(expert_name, config)
    if hasattr(expert, "warmup"):
        expert.warmup()
    out = {}
    for scene_type, pairs in problems.items():
        rows, modes, wall, cpu, jd = [], Counter(), 0.0, 0.0, []
        for i, pair in enumerate(pairs):
            jd.append(float(np.abs(pair.start.config - pair.goal.config).max()))
            t0, c0 = time.perf_counter(), time.process_time()
            outcomes = expert.solve_pair(pair, np.random.default_rng([seed, i]))
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
            for o in outcomes:
                modes.update(o.error_codes)
                if o.accepted:
                    rows.append(hand_rotation(o.trajectory))
        a = np.array(rows).reshape(-1, 3)
        n = 2 * len(pairs)
        out[scene_type] = {
            "trajectories": n,
            "accepted": len(rows),
            "success_pct": 100.0 * len(rows) / n if n else float("nan"),
            "ee_path_cm": _ms(100 * a[:, 0]),
            "rotation_deg": _ms(a[:, 1]),
            "beyond_direct_deg": _ms(a[:, 2]),
            "over_270_pct": 100.0 * float(np.mean(a[:, 1] > 270)) if len(a) else float("nan"),
            "max_rotation_deg": float(a[:, 1].max()) if len(a) else float("nan"),
            "start_goal_joint_maxdiff_rad": _ms(jd),
            "failure_modes": dict(sorted(modes.items())),
            "wall_s": wall,
            "accepted_per_core_hour": 3600.0 * len(rows) / wall if wall > 0 else float("nan"),
            "cpu_s": cpu,
            "accepted_per_cpu_hour": 3600.0 * len(rows) / cpu if cpu > 0 else float("nan"),
            "_rows": a.tolist(),
        }
        r = out[scene_type]
        print(f"{expert_name} {scene_type}: {r['accepted']}/{n} rot {r['rotation_deg'][0]:.0f} beyond {r['beyond_direct_deg'][0]:.0f} "
              f"path {r['ee_path_cm'][0]:.0f} >270 {r['over_270_pct']:.0f}% {r['failure_modes']}", file=sys.stderr)
    allrows = np.array([x for r in out.values() for x in r["_rows"]]).reshape(-1, 3)
    out["all"] = {
        "accepted": len(allrows),
        "trajectories": sum(r["trajectories"] for r in out.values()),
        "ee_path_cm": _ms(100 * allrows[:, 0]),
        "rotation_deg": _ms(allrows[:, 1]),
        "beyond_direct_deg": _ms(allrows[:, 2]),
        "over_270_pct": 100.0 * float(np.mean(allrows[:, 1] > 270)) if len(allrows) else float("nan"),
        "accepted_per_core_hour": 3600.0 * len(allrows) / sum(r["wall_s"] for r in out.values() if "wall_s" in r),
        "accepted_per_cpu_hour": 3600.0 * len(allrows) / sum(r["cpu_s"] for r in out.values() if "cpu_s" in r),
    }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    p.add_argument("--per-type", type=int, default=6)
    p.add_argument("--pairs-per-scene", type=int, default=2)
    p.add_argument("--job-seed", type=int, default=1000)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--types", default="", help="comma-separated scene types (default: all four)")
    p.add_argument("--hybrid", action="append", default=[], help="HybridExpertConfig override NAME=VALUE")
    p.add_argument("--planner", action="append", default=[], help="SE3PlannerConfig override NAME=VALUE (Hybrid)")
    p.add_argument("--fabric", action="append", default=[], help="FabricConfig override NAME=VALUE (Hybrid)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    def overrides(items):
        out = {}
        for item in items:
            k, v = item.split("=", 1)
            try:
                out[k] = json.loads(v)
            except json.JSONDecodeError:
                out[k] = v
        return out

    fabric, hybrid = overrides(args.fabric), overrides(args.hybrid)
    if args.planner:
        from experts.hybrid.config import SE3PlannerConfig

        hybrid["planner"] = dataclasses.replace(SE3PlannerConfig(), **overrides(args.planner))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    problems = _problem_set(args.per_type, args.job_seed, args.pairs_per_scene)
    if args.types:
        problems = {k: v for k, v in problems.items() if k in args.types.split(",")}
    result = {"args": vars(args), "loadavg_before": load0, "problem_set_s": time.perf_counter() - t0, "experts": {}}
    for name in (("global", "hybrid") if args.expert == "both" else (args.expert,)):
        result["experts"][name] = run(name, problems, args.seed, fabric, hybrid)
    result["loadavg_after"] = os.getloadavg()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({n: r["all"] for n, r in result["experts"].items()}, indent=1))
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # ompl 1.7.0 crashes in interpreter teardown
