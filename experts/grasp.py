"""The parallel gripper's symmetry: a `right_gripper` target T and T·Rz(π) are the same grasp.

The Panda hand's two fingers close symmetrically about the approach axis (z of `right_gripper`), so
a grasp turned by π about that axis puts the fingers on the same two faces. With symmetric grasps
on (``symmetric_grasp`` in both expert configs, default True) an expert may reach either twin, the
verification measures the orientation error against the nearer one, and the outcome carries the
twin actually reached (stored as the shard's ``target_pose``). The origin of the frame is the same
for both twins, so position errors and support volumes do not change.

Frames: every pose is `T_right_gripper_in_base` (4, 4); Rz(π) acts on the right (in the gripper
frame): T·Rz(π) = [R·diag(−1, −1, 1) | p].
"""

from __future__ import annotations

import numpy as np

from robot.transforms import rotation_angle

__all__ = ["FLIP", "flip", "twins", "nearer_twin", "rotation_to_nearer"]

#: Rz(π) as a 4×4 transform (in the gripper frame).
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])
FLIP.flags.writeable = False


def flip(T: np.ndarray) -> np.ndarray:
    """T·Rz(π) for poses (..., 4, 4): the x and y axes negated, z axis and origin unchanged."""
    out = np.array(T, dtype=np.float64, copy=True)
    out[..., :3, 0:2] *= -1.0
    return out


def twins(T: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """(2, 4, 4) = [T, T·Rz(π)] when `symmetric`, else (1, 4, 4) = [T]."""
    T = np.asarray(T, dtype=np.float64).reshape(4, 4)
    return np.stack([T, flip(T)]) if symmetric else T[None].copy()


def nearer_twin(T_target: np.ndarray, R_reference: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """The twin of `T_target` (4, 4) whose rotation is nearer (geodesic angle) to `R_reference` (3, 3)
    (e.g. the final hand rotation, or the start's); T_target itself on a tie or when not symmetric."""
    T_target = np.asarray(T_target, dtype=np.float64).reshape(4, 4)
    if not symmetric:
        return T_target.copy()
    R = np.asarray(R_reference, dtype=np.float64)[:3, :3]
    both = twins(T_target)
    ang = rotation_angle(np.broadcast_to(R, (2, 3, 3)), both[:, :3, :3])
    return both[1] if ang[1] < ang[0] else T_target.copy()


def rotation_to_nearer(R_from: np.ndarray, T_target: np.ndarray, symmetric: bool = True) -> float:
    """Geodesic angle [rad] from R_from (3, 3) to the nearer twin of T_target (4, 4)."""
    T = nearer_twin(T_target, R_from, symmetric)
    return float(rotation_angle(np.asarray(R_from, dtype=np.float64)[:3, :3], T[:3, :3]))
