"""Throughput of the robot package, per core: FK, IK, sphere checks, pybullet and FCL checks.

    .venv/bin/python bench/robot.py                # default sizes (about a minute)
    .venv/bin/python bench/robot.py --quick        # smaller batches and fewer repeats

Every figure is the median of `--repeats` timed runs after one warm-up run (numba compile
excluded), single-threaded (BLAS/OpenMP threads pinned to 1). The scene has 20 primitives: a
table and 19 boxes and cylinders on and around it, so a realistic share of configurations collides.
Writes bench/results/robot.json (with the machine's load average) and prints a markdown table.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

# This file is named like the `robot` package: drop bench/ from sys.path so imports find the package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


def bench_scene(seed: int = 0):
    """A fixed 20-primitive tabletop-like scene (base frame)."""
    from robot.primitives import Cuboid, Cylinder, Obstacles

    rng = np.random.default_rng(seed)
    prims = [Cuboid([0.8, 0.0, 0.1], [0.9, 1.6, 0.04])]
    while len(prims) < 20:
        c = [rng.uniform(0.4, 1.2), rng.uniform(-0.75, 0.75), 0.0]
        h = rng.uniform(0.05, 0.35)
        c[2] = 0.12 + h / 2
        if rng.random() < 0.7:
            prims.append(Cuboid(c, [rng.uniform(0.05, 0.15), rng.uniform(0.05, 0.15), h],
                                [np.cos(a := rng.uniform(0, np.pi / 4)), 0, 0, np.sin(a)]))
        else:
            prims.append(Cylinder(c, rng.uniform(0.025, 0.075), h))
    return Obstacles.from_primitives(prims)


def timed(fn, repeats: int) -> tuple[float, object]:
    """Median wall time [s] of fn() over `repeats` runs after one warm-up; and the last result."""
    out = fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4096, help="configurations per FK / sphere call")
    parser.add_argument("--mesh-configs", type=int, default=1000, help="configurations for pybullet / FCL")
    parser.add_argument("--ik-poses", type=int, default=512, help="poses per IK call (8 q7 values each)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--quick", action="store_true", help="batch 1024, 200 mesh configs, 3 repeats")
    parser.add_argument("--out", type=Path, default=_HERE / "results" / "robot.json")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.mesh_configs, args.ik_poses, args.repeats = 1024, 200, 128, 3
    for name in ("batch", "mesh_configs", "ik_poses", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")

    from robot.collision.fcl_checker import FclChecker
    from robot.collision.pybullet_checker import PybulletChecker
    from robot.collision.spheres import SphereChecker
    from robot.constants import JOINT_LIMITS, REAL_JOINT_LIMITS
    from robot.kinematics import EEF_INDEX, fk

    rng = np.random.default_rng(0)
    q = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (args.batch, 7))
    scene = bench_scene()
    rows = []

    def add(name, per_s, unit, note=""):
        rows.append({"name": name, "per_s": per_s, "unit": unit, "note": note})

    t, _ = timed(lambda: fk(q), args.repeats)
    add("FK (numpy, all 13 frames)", args.batch / t, "configs/s", f"batch {args.batch}")

    spheres = SphereChecker(scene)
    t, hit = timed(lambda: spheres.env_collision(q), args.repeats)
    add("sphere env check", args.batch / t, "configs/s", f"{len(scene)} primitives, {hit.mean():.0%} in collision")
    t, hit = timed(lambda: spheres.self_collision(q), args.repeats)
    add("sphere self check", args.batch / t, "configs/s", f"{spheres.num_self_pairs} sphere pairs, {hit.mean():.0%} colliding")
    t, hit = timed(lambda: spheres.in_collision(q), args.repeats)
    add("sphere env + self check", args.batch / t, "configs/s", f"{hit.mean():.0%} in collision")
    t, _ = timed(lambda: spheres.sphere_distance_gradients(q), max(1, args.repeats // 2))
    add("sphere distances + gradients", args.batch / t, "configs/s", f"{len(spheres.radii)} spheres x {len(scene)} primitives")
    poses = fk(q)[:, EEF_INDEX]
    t, _ = timed(lambda: spheres.gripper_collision(poses), args.repeats)
    add("sphere gripper check (SE(3))", args.batch / t, "poses/s", "hand + fingers")

    qm = q[: args.mesh_configs]
    pb = PybulletChecker(scene)
    fc = FclChecker(scene)
    for label, checker in (("pybullet", pb), ("FCL", fc)):
        t, hit = timed(lambda: checker.env_collision(qm), max(1, args.repeats // 2))
        add(f"{label} env check", len(qm) / t, "configs/s", f"{1e6 * t / len(qm):.0f} µs/config, {hit.mean():.0%} in collision")
        t, hit = timed(lambda: checker.self_collision(qm), max(1, args.repeats // 2))
        add(f"{label} self check", len(qm) / t, "configs/s", f"{1e6 * t / len(qm):.0f} µs/config")
    pb.close()

    try:
        from robot.ik import ik_batch
    except ImportError as exc:  # IK is another module; skip it gracefully if absent
        add("IK (closed form)", float("nan"), "solutions/s", f"skipped: {exc}")
    else:
        qi = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], (args.ik_poses, 7))
        target = fk(qi)[:, EEF_INDEX]
        q7 = rng.uniform(REAL_JOINT_LIMITS[6, 0], REAL_JOINT_LIMITS[6, 1], (args.ik_poses, 8))
        t, (_, valid) = timed(lambda: ik_batch(target, q7), args.repeats)
        add("IK (closed form, FK-verified)", valid.sum() / t, "solutions/s",
            f"{args.ik_poses} poses x 8 q7: {args.ik_poses * 8 / t:,.0f} (pose, q7)/s, {valid.sum() / (args.ik_poses * 8):.2f} branches each")

    result = {
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "load_average": os.getloadavg()},
        "python": sys.version.split()[0],
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "results": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"| benchmark (1 core, load {os.getloadavg()[0]:.1f}) | rate | unit | note |")
    print("|---|---:|---|---|")
    for r in rows:
        rate = "skipped" if not np.isfinite(r["per_s"]) else f"{r['per_s']:,.0f}"
        print(f"| {r['name']} | {rate} | {r['unit']} | {r['note']} |")
    print(f"\nwrote {args.out}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
