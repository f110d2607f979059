"""A PNG of one planned problem: obstacles (wireframes), the EE path and the arm at start and end.

Matplotlib (Agg) only; used by `mpigen plan --render DIR`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot.kinematics import fk, eef_pose
from robot.transforms import quat_to_matrix

_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _box_corners(center, dims, quat) -> np.ndarray:
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    return np.asarray(center) + (signs * 0.5 * np.asarray(dims)) @ quat_to_matrix(np.asarray(quat)).T


def _draw_arm(ax, q: np.ndarray, color: str, label: str) -> None:
    pts = fk(q[None])[0, :10, :3, 3]
    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-o", color=color, ms=2, lw=2, label=label)


def render_problem(path: str | Path, problem, trajectory: np.ndarray | None, title: str = "") -> Path:
    """Write a PNG of `problem` (and `trajectory` (T, 7) [rad] when given) to `path`."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    obs = problem.obstacles
    for c, d, q in zip(obs.cuboid_centers, obs.cuboid_dims, obs.cuboid_quats):
        k = _box_corners(c, d, q)
        for a, b in _EDGES:
            ax.plot(*zip(k[a], k[b]), color="0.5", lw=0.6)
    for c, r, h, q in zip(obs.cylinder_centers, obs.cylinder_radii, obs.cylinder_heights, obs.cylinder_quats):
        k = _box_corners(c, [2 * r, 2 * r, h], q)  # bounding box of the cylinder
        for a, b in _EDGES:
            ax.plot(*zip(k[a], k[b]), color="tab:brown", lw=0.6)
    _draw_arm(ax, np.asarray(problem.start_config, dtype=np.float64), "tab:blue", "start")
    target = np.asarray(problem.goal.pose)[:3, 3]
    ax.scatter(*target, color="tab:red", s=40, label="target")
    if trajectory is not None:
        ee = eef_pose(np.asarray(trajectory))[:, :3, 3]
        ax.plot(ee[:, 0], ee[:, 1], ee[:, 2], color="tab:green", lw=1.5, label="EE path")
        _draw_arm(ax, np.asarray(trajectory)[-1], "tab:orange", "end")
    ax.set_xlim(-0.2, 1.0)
    ax.set_ylim(-0.6, 0.6)
    ax.set_zlim(-0.1, 1.1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
