"""The fabric kernel against an earlier revision of it: bit identity and time per step.

Loads experts/hybrid/fabric.py as it was at `--rev` (git show) next to the current one and runs both
controllers on the same rollouts: 5 configs (defaults, plain posture, Euclidean energy, no self
barriers, margins) × 4 targets × 4 rollout variants (no posture, null-space posture, plain posture,
given qd0) among four boxes and a cylinder, and compares every path and statistic bit for bit; then
times 6 rollouts with the null-space posture (CPU time, best of `--reps`, per integration step).

    PYTHONPATH=$PWD .venv/bin/python bench/fabric_kernel.py --rev e718e11

Writes bench/results/fabric_kernel.json (with the load average) and prints it.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# numba's on-disk cache of experts/hybrid/leaves.py would otherwise record overloads typed with the
# old module's FabricGains ("fabric_old"), which every later process then fails to unpickle
# (ModuleNotFoundError: fabric_old): this run compiles into a cache of its own
os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="fabric_kernel_numba_"))

import numpy as np  # noqa: E402

_ROOT = Path(__file__).resolve().parent.parent


def _load_old(rev: str):
    text = subprocess.run(
        ["git", "show", f"{rev}:experts/hybrid/fabric.py"], cwd=_ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp()) / "fabric_old.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("fabric_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fabric_old"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="e718e11", help="git revision of the reference kernel")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    sys.path.insert(0, str(_ROOT))
    import experts.hybrid.fabric as new
    from experts.hybrid.config import FabricConfig
    from robot.constants import NEUTRAL_CONFIG
    from robot.kinematics import eef_pose
    from robot.primitives import Obstacles

    old = _load_old(args.rev)
    q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
    obs = Obstacles(
        cuboid_centers=np.array([[0.5, 0.0, 0.25], [0.3, 0.3, 0.6], [0.0, 0.0, -0.05], [0.2, -0.4, 0.5]]),
        cuboid_dims=np.array([[0.1, 0.5, 0.5], [0.2, 0.2, 0.05], [2.0, 2.0, 0.1], [0.1, 0.1, 0.6]]),
        cuboid_quats=np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)),
        cylinder_centers=np.array([[0.4, -0.3, 0.4]]), cylinder_radii=np.array([0.05]),
        cylinder_heights=np.array([0.3]), cylinder_quats=np.array([[0.8, 0.3, 0.1, 0.2]]),
    )
    rng = np.random.default_rng(5)
    cfgs = [FabricConfig(), FabricConfig(posture_nullspace=False), FabricConfig(energy_metric="euclidean"),
            FabricConfig(self_barrier_gain=0.0),
            FabricConfig(barrier_margin=0.03, self_barrier_cutoff=0.2, self_barrier_margin=0.05)]
    n = same = 0
    for cfg in cfgs:
        co, cn = old.FabricController(obs, cfg), new.FabricController(obs, cfg)
        for _ in range(4):
            qg = q0 + rng.uniform(-0.9, 0.9, 7)
            wps = np.stack([eef_pose(q0 + (qg - q0) * s) for s in np.linspace(0, 1, 9)])
            for kw in ({}, {"posture_config": qg}, {"posture_config": q0, "posture_nullspace": False},
                       {"qd0": rng.normal(0, 0.3, 7)}):
                a, b = co.rollout(q0, wps, **kw), cn.rollout(q0, wps, **kw)
                n += 1
                same += a.path.tobytes() == b.path.tobytes() and (
                    a.status, a.steps, a.min_clearance, a.max_speed, a.position_error, a.rotation_error
                ) == (b.status, b.steps, b.min_clearance, b.max_speed, b.position_error, b.rotation_error)
    cases = []
    for _ in range(6):
        qg = q0 + rng.uniform(-0.9, 0.9, 7)
        cases.append(np.stack([eef_pose(q0 + (qg - q0) * s) for s in np.linspace(0, 1, 8)]))
    best = {}
    for rep in range(args.reps):
        for name, mod in (("reference", old), ("current", new)):
            c = mod.FabricController(obs, FabricConfig())
            t, steps = time.process_time(), 0
            for w in cases:
                steps += c.rollout(q0, w, posture_config=q0).steps
            best[name] = min(best.get(name, 1e9), (time.process_time() - t) / steps * 1e6)
    result = {
        "rev": args.rev, "rollouts": n, "bit_identical": int(same),
        "us_per_step": {k: round(v, 2) for k, v in best.items()}, "steps": steps,
        "loadavg": os.getloadavg(),
    }
    out = _ROOT / "bench" / "results" / "fabric_kernel.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result), flush=True)
    os._exit(0)


if __name__ == "__main__":
    main()
