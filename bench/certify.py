"""Independent re-check of stored trajectories, and the speed of the certificate against spaced checks.

``recheck`` (default): every accepted trajectory of a dataset is re-checked with pybullet's meshes at
fine joint steps (default 0.25° per joint between configurations), through code of its own: its own
pybullet client, the Panda URDF of pybullet_data loaded here, the obstacles built here from the
shard arrays, none of robot.collision's checkers. A penetration is a closest distance below minus
pybullet's 1 mm mesh margin (the true hull surfaces intersect). Reports, per scene type and expert,
the trajectories checked, the penetrations found, the smallest distance, and the time.

``compare``: on the same trajectories, the time of experts.verify's environment certificate
(conservative advancement, robot.collision.certify) against the alternative rule of checks spaced
so that no point of the robot moves more than `--spacing` between them (each check then needs
clearance ≥ margin + spacing / 2 for the same guarantee), both with the sphere model first.

    .venv/bin/python bench/certify.py /tmp/heldout                 # recheck
    .venv/bin/python bench/certify.py /tmp/heldout --compare --limit 60

Writes bench/results/certify.json (or --out) with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

#: pybullet's margin around convex meshes [m] (its distances include it).
PYBULLET_MESH_MARGIN = 0.001


def _trajectories(path: str, limit: int | None):
    """(scene_type, expert, trajectory (50, 7), obstacle arrays dict) of the accepted rows."""
    from schemas.arrays import OBSTACLE_ARRAYS
    from schemas.reader import open_dataset

    ds = open_dataset(path)
    idx = ds.read_index(columns=["accepted", "shard", "row", "scene_type", "expert"])
    idx = idx.filter(idx["accepted"])
    shards = {}
    rows = list(zip(idx["shard"].to_pylist(), idx["row"].to_pylist(), idx["scene_type"].to_pylist(),
                    idx["expert"].to_pylist()))
    if limit is not None:
        rows = rows[:limit]
    for sid, row, stype, expert in rows:
        shard = shards.setdefault(sid, ds.open_shard(sid))
        traj = shard.trajectory(row).astype(np.float64)
        scene = shard.scene(int(shard.array("scene_row")[row]))
        yield stype, expert, traj, {n: np.asarray(scene[n], np.float64) for n in OBSTACLE_ARRAYS}


class _Bullet:
    """A pybullet DIRECT client with the Panda (fingers 0.025 m) and a scene's obstacles."""

    def __init__(self):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.cid = p.connect(p.DIRECT)
        urdf = os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf")
        self.robot = p.loadURDF(urdf, [0, 0, 0], useFixedBase=True, physicsClientId=self.cid)
        self.arm = []
        for j in range(p.getNumJoints(self.robot, physicsClientId=self.cid)):
            info = p.getJointInfo(self.robot, j, physicsClientId=self.cid)
            if info[2] == p.JOINT_REVOLUTE:
                self.arm.append(j)
            elif info[2] == p.JOINT_PRISMATIC:
                p.resetJointState(self.robot, j, 0.025, physicsClientId=self.cid)
        assert len(self.arm) == 7
        self.bodies = []

    def set_scene(self, arrays: dict) -> None:
        p = self.p
        for b in self.bodies:
            p.removeBody(b, physicsClientId=self.cid)
        self.bodies = []
        for c, d, q in zip(arrays["cuboid_centers"], arrays["cuboid_dims"], arrays["cuboid_quats"]):
            if np.all(d > 0):
                s = p.createCollisionShape(p.GEOM_BOX, halfExtents=(d / 2).tolist(), physicsClientId=self.cid)
                self.bodies.append(p.createMultiBody(0, s, basePosition=c.tolist(),
                                                     baseOrientation=[q[1], q[2], q[3], q[0]], physicsClientId=self.cid))
        for c, r, h, q in zip(arrays["cylinder_centers"], arrays["cylinder_radii"], arrays["cylinder_heights"],
                              arrays["cylinder_quats"]):
            if r > 0 and h > 0:
                s = p.createCollisionShape(p.GEOM_CYLINDER, radius=float(r), height=float(h), physicsClientId=self.cid)
                self.bodies.append(p.createMultiBody(0, s, basePosition=c.tolist(),
                                                     baseOrientation=[q[1], q[2], q[3], q[0]], physicsClientId=self.cid))

    def min_distance(self, q: np.ndarray, cap: float = 0.05) -> float:
        p = self.p
        for j, v in zip(self.arm, q):
            p.resetJointState(self.robot, j, float(v), physicsClientId=self.cid)
        best = cap
        for b in self.bodies:
            for pt in p.getClosestPoints(self.robot, b, cap, physicsClientId=self.cid):
                best = min(best, pt[8])
        return best + PYBULLET_MESH_MARGIN


def fine_path(traj: np.ndarray, step_rad: float) -> np.ndarray:
    """The polyline with ≤ step_rad per joint between configurations (own implementation)."""
    out = [traj[:1]]
    for a, b in zip(traj[:-1], traj[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / step_rad)))
        out.append(a + np.arange(1, n + 1)[:, None] / n * (b - a))
    return np.concatenate(out)


def recheck(args) -> dict:
    bullet = _Bullet()
    step = np.radians(args.step_deg)
    groups = defaultdict(lambda: {"trajectories": 0, "penetrations": 0, "configs": 0, "min_distance_mm": np.inf})
    t0 = time.perf_counter()
    worst = []
    for stype, expert, traj, arrays in _trajectories(args.path, args.limit):
        bullet.set_scene(arrays)
        dense = fine_path(traj, step)
        d = np.array([bullet.min_distance(q) for q in dense])
        g = groups[f"{stype}/{expert}"]
        g["trajectories"] += 1
        g["configs"] += len(dense)
        g["min_distance_mm"] = min(g["min_distance_mm"], float(d.min() * 1000))
        if d.min() < 0:
            g["penetrations"] += 1
            worst.append({"scene_type": stype, "expert": expert, "depth_mm": float(-d.min() * 1000)})
    total = {"trajectories": sum(g["trajectories"] for g in groups.values()),
             "penetrations": sum(g["penetrations"] for g in groups.values()),
             "configs": sum(g["configs"] for g in groups.values()),
             "seconds": time.perf_counter() - t0}
    return {"mode": "recheck", "step_deg": args.step_deg, "groups": dict(groups), "total": total, "penetrating": worst}


def compare(args) -> dict:
    """Certificate vs spaced checks: wall time of the environment test per trajectory."""
    from experts.verify import certified_env
    from robot.collision.certify import mesh_distance_fn, motion_bound, reach_table, sphere_distance_fn
    from robot.collision.ensemble import CollisionEnsemble
    from robot.collision.spheres import SphereChecker
    from robot.primitives import Obstacles

    margin, spacing = args.margin_mm / 1000.0, args.spacing_mm / 1000.0
    t_ca = t_sp = 0.0
    n = agree = 0
    mesh_ca = mesh_sp = 0
    for _, _, traj, arrays in _trajectories(args.path, args.limit):
        obstacles = Obstacles.from_arrays(**arrays)
        spheres, ens = SphereChecker(obstacles), CollisionEnsemble(obstacles)
        spheres.sphere_distances(traj[:2])
        ens.pybullet.link_distances(traj[:1])  # warm both
        t = time.perf_counter()
        cert = certified_env(traj, obstacles, margin_m=margin, spheres=spheres, get_ensemble=lambda: ens)
        t_ca += time.perf_counter() - t
        mesh_ca += cert.mesh_checked
        # spaced: no point moves more than `spacing` between checks; each check needs ≥ margin + spacing/2
        t = time.perf_counter()
        reach = reach_table()
        bound = motion_bound(traj[:-1], traj[1:], reach.link).max(axis=1)
        pieces = np.maximum(1, np.ceil(bound / spacing)).astype(int)
        dense = np.concatenate([traj[i] + np.arange(k)[:, None] / k * (traj[i + 1] - traj[i])
                                for i, k in enumerate(pieces)] + [traj[-1:]])
        need = margin + spacing / 2
        sd = sphere_distance_fn(spheres)(dense).min(axis=1)
        todo = dense[sd < need]
        mfn, _ = mesh_distance_fn(ens.pybullet)
        ok_sp = bool(np.all(mfn(todo).min(axis=1) >= need)) if len(todo) else True
        t_sp += time.perf_counter() - t
        mesh_sp += len(todo)
        n += 1
        agree += int((cert.code is None) == ok_sp)
    return {"mode": "compare", "margin_mm": args.margin_mm, "spacing_mm": args.spacing_mm, "trajectories": n,
            "certificate_ms_per_trajectory": 1000 * t_ca / max(n, 1), "spaced_ms_per_trajectory": 1000 * t_sp / max(n, 1),
            "certificate_mesh_configs": mesh_ca, "spaced_mesh_configs": mesh_sp, "same_verdict": agree}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", help="dataset directory or URL")
    parser.add_argument("--step-deg", type=float, default=0.25, help="joint step of the re-check [deg]")
    parser.add_argument("--limit", type=int, default=None, help="at most this many accepted trajectories")
    parser.add_argument("--compare", action="store_true", help="time the certificate against spaced checks")
    parser.add_argument("--margin-mm", type=float, default=5.0)
    parser.add_argument("--spacing-mm", type=float, default=10.0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    load0 = os.getloadavg()
    result = compare(args) if args.compare else recheck(args)
    result.update(dataset=args.path, load_avg=load0, load_avg_end=os.getloadavg())
    out = Path(args.out or _HERE / "results" / ("certify_compare.json" if args.compare else "certify_recheck.json"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, default=float))
    print(json.dumps(result, indent=1, default=float))
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)
