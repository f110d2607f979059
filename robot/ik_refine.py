"""Pose errors and damped least-squares refinement of IK branches (frames: `right_gripper` in base)."""

from __future__ import annotations

import numpy as np

from robot.kinematics import EEF_INDEX, eef_jacobian_of, eef_pose, fk

__all__ = ["newton_refine", "pose_error", "rotation_log"]

_NEWTON_STEPS = 6
_NEWTON_DAMPING = 1e-6


def pose_error(q: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] error of FK(q) against target poses.

    Args:
        q: (B, 7) [rad], finite.
        poses: T_gripper_in_base targets, (B, 4, 4).

    Returns:
        (position error (B,), geodesic rotation error (B,)).
    """
    fk_pose = eef_pose(q)
    dp = np.linalg.norm(fk_pose[:, :3, 3] - poses[:, :3, 3], axis=-1)
    tr = np.einsum("bij,bij->b", fk_pose[:, :3, :3], poses[:, :3, :3])
    # arccos loses precision near 0; the chord form is exact to rounding there.
    chord = np.linalg.norm(fk_pose[:, :3, :3] - poses[:, :3, :3], axis=(-2, -1))
    small = chord < 1e-3
    near = 2.0 * np.arcsin(np.clip(chord / (2.0 * np.sqrt(2.0)), 0.0, 1.0))
    ang = np.where(small, near, np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    return dp, ang


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (B, 3) [rad] of rotations (B, 3, 3) with angle < π (accurate near 0)."""
    vee = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
    s = 0.5 * np.linalg.norm(vee, axis=-1)
    cth = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    ang = np.arctan2(s, cth)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(s > 1e-12, ang / np.where(s > 1e-12, s, 1.0), 1.0)
    return 0.5 * vee * factor[:, None]


def newton_refine(q: np.ndarray, poses: np.ndarray, steps: int = _NEWTON_STEPS) -> np.ndarray:
    """Damped least-squares steps towards target poses, on all seven joints.

    Each step: error e = (p_target − p, log(R_target Rᵀ)) in the base frame (6,), geometric Jacobian
    J (6, 7) of `right_gripper` (rows v, ω in the base frame), dq = Jᵀ (J Jᵀ + λ I)⁻¹ e, λ = 1e-6.

    Args:
        q: (B, 7) [rad], close to a solution (the step is not limited).
        poses: T_gripper_in_base targets, (B, 4, 4).
        steps: number of steps (fixed; no early exit).

    Returns:
        refined q (B, 7) [rad], not wrapped into the limits.
    """
    q = q.copy()
    eye = np.eye(6)
    for _ in range(steps):  # a fixed, small number of steps, each over the whole batch
        frames = fk(q)  # one FK gives the pose and the Jacobian
        cur = frames[:, EEF_INDEX]
        e = np.concatenate(
            [poses[:, :3, 3] - cur[:, :3, 3], rotation_log(poses[:, :3, :3] @ np.swapaxes(cur[:, :3, :3], -1, -2))], -1
        )
        jac = eef_jacobian_of(frames)
        jjt = jac @ np.swapaxes(jac, -1, -2) + _NEWTON_DAMPING * eye
        q += np.einsum("bji,bj->bi", jac, np.linalg.solve(jjt, e[..., None])[..., 0])
    return q
