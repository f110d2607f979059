"""Retreat moves: back the hand out of a pocket or drawer along its approach axis.

A candidate configuration deep in a cubby or a drawer often has almost no clearance (the sphere
model's, e.g. 0.3 mm), and the only free way out is a narrow tube along the gripper's approach
axis; AIT* then needs many samples to find it (measured: 2-3 of 10 seeds find a path within
0.5 s from such a start). :func:`retreat_path` walks the hand back along −z of `right_gripper`
(orientation kept) with damped least-squares Jacobian steps, every step and the segment to it
checked by the caller's batched validity function, until the clearance reaches `clearance_m` or the
hand moved `max_distance_m`. The planner then starts (or ends) at the retreat's last configuration
and the retreat segments are joined to the path; the whole path is shortcut, smoothed and verified
as usual.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from experts.global_expert.ompl_joint import segment_configs
from robot.kinematics import eef_jacobian, eef_pose


def retreat_path(
    q: np.ndarray,
    is_valid: Callable[[np.ndarray], np.ndarray],
    clearance: Callable[[np.ndarray], np.ndarray],
    *,
    step_m: float = 0.01,
    max_distance_m: float = 0.15,
    clearance_m: float = 0.03,
    resolution_rad: float = float(np.radians(3.0)),
    damping: float = 0.05,
) -> np.ndarray:
    """Configurations (N, 7), N ≥ 1, from `q` backing the hand out along −z of `right_gripper`.

    Args:
        q: (7,) start configuration [rad] (row 0 of the result).
        is_valid: batched validity ((B, 7) -> bool (B,)), e.g. limits + sphere checker.
        clearance: batched clearance ((B, 7) -> (B,) [m]), e.g. SphereChecker.min_distance.
        step_m: hand displacement per step [m].
        max_distance_m: stop after the hand moved this far [m].
        clearance_m: stop once the clearance reaches this [m].
        resolution_rad: joint resolution at which each step's segment is checked [rad].
        damping: damped least-squares factor.

    Returns:
        The valid retreat (only `q` when no step is possible or `q` is already clear).
    """
    q = np.asarray(q, dtype=np.float64)
    out = [q]
    if float(clearance(q[None])[0]) >= clearance_m:
        return np.array(out)
    target = eef_pose(q[None])[0]
    approach = target[:3, 2]
    rot = target[:3, :3]
    moved = 0.0
    cur = q
    while moved < max_distance_m - 1e-9:
        moved = min(max_distance_m, moved + step_m)
        goal_pos = target[:3, 3] - moved * approach
        nxt = cur
        for _ in range(3):  # a few Newton steps onto the retreat line (orientation kept)
            pose = eef_pose(nxt[None])[0]
            err_p = goal_pos - pose[:3, 3]
            r_err = rot @ pose[:3, :3].T
            err_w = 0.5 * np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
            err = np.concatenate([err_p, err_w])
            if np.abs(err).max() < 1e-4:
                break
            j = eef_jacobian(nxt[None])[0]
            nxt = nxt + j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(6), err)
        seg = segment_configs(cur, nxt, resolution_rad)
        if not np.all(is_valid(seg)):
            break
        out.append(nxt)
        cur = nxt
        if float(clearance(nxt[None])[0]) >= clearance_m:
            break
    return np.array(out)


__all__ = ["retreat_path"]
