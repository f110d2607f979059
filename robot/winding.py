"""Which way a joint-space motion winds the hand: the `right_gripper` rotation lifted to unit quaternions.

Every Panda joint turns its child frame about local z, so the hand rotation is a product of fixed
rotations and Rz(q_j); lifting each Rz(q_j) to the unit quaternion (cos(q_j/2), 0, 0, sin(q_j/2))
gives :func:`hand_quaternion_lift`, a *continuous* map from joint space to the unit quaternions
(SU(2), the double cover of SO(3)) whose image of q is one of the two quaternions of q's hand
rotation. Two consequences:

- Rotations of SO(3) have two homotopy classes of paths between two fixed rotations (π1(SO(3)) =
  Z/2): the short way and the way around, which must turn through at least 2π − θ, θ the direct
  angle. The joint box is convex, so every joint path between two configurations is homotopic
  to the straight one, and *all of them wind the hand the same way*. Which way is decided by the
  two configurations alone: the lifts agree in sign (L(a)·L(b) ≥ 0) for the short way.
- The hand rotation travelled along any joint path from a to b is at least
  :func:`min_hand_rotation` = 2·arccos(L(a)·L(b)) ∈ [0, 2π] [rad] (the lift is a local isometry up
  to the factor 2, and no path on the unit sphere S³ is shorter than the great-circle arc).

So an IK goal whose lift has the opposite sign of the start's forces every planner, shortcut and
spline to turn the hand by at least 360° − θ: a hand "spin" no later stage can remove
(docs/experts.md, the Global expert's goal set).

Frames: T_link_in_base as in robot.kinematics; quaternions (w, x, y, z).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from robot.kinematics import as_batch, eef_path, eef_pose
from robot.transforms import matrix_to_quat, rotation_angle

__all__ = ["hand_quaternion_lift", "line_hand_rotation", "min_hand_rotation"]


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (..., 4) (w, x, y, z), broadcast."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


@lru_cache(maxsize=1)
def _eef_steps() -> tuple[tuple[np.ndarray, bool], ...]:
    """(quaternion of the step's fixed origin rotation (4,), revolute?) per step from the base to
    `right_gripper` (the URDF chain of robot.kinematics, finger branches left out)."""
    return tuple((matrix_to_quat(origin[:3, :3]), typ == "revolute") for _, typ, origin in eef_path())


def hand_quaternion_lift(q: np.ndarray) -> np.ndarray:
    """The continuous lift of the `right_gripper` rotation to unit quaternions, (B, 4) (or (4,)).

    Args:
        q: joint positions [rad], (B, 7) or (7,).

    Returns:
        L(q) (w, x, y, z): a quaternion of the hand rotation of eef_pose(q), continuous in q (so
        not sign-normalised: w may be negative).
    """
    qb, single = as_batch(q)
    out = np.zeros((qb.shape[0], 4))
    out[:, 0] = 1.0
    j = 0
    for fixed, revolute in _eef_steps():
        out = _qmul(out, fixed)
        if revolute:
            half = 0.5 * qb[:, j]
            rz = np.zeros((qb.shape[0], 4))
            rz[:, 0], rz[:, 3] = np.cos(half), np.sin(half)
            out = _qmul(out, rz)
            j += 1
    return out[0] if single else out


def min_hand_rotation(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """The least hand rotation [rad] any joint-space path from q_from to q_to travels, (B,) in [0, 2π].

    θ (the direct angle between the two hand rotations) when the two configurations wind the hand
    the short way, 2π − θ when every path between them must go the way around (module docstring).

    Args:
        q_from: (7,) or (B, 7) [rad].
        q_to: (7,) or (B, 7) [rad] (broadcast against q_from).
    """
    a = hand_quaternion_lift(np.atleast_2d(q_from))
    b = hand_quaternion_lift(np.atleast_2d(q_to))
    return 2.0 * np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def line_hand_rotation(q_from: np.ndarray, q_to: np.ndarray, samples: int = 32) -> np.ndarray:
    """Hand rotation travelled [rad] along the straight joint segments q_from → q_to, (B,).

    The sum of the geodesic angles between the `right_gripper` rotations at `samples` evenly spaced
    points of each segment (ends included): what a joint-space shortest path turns the hand by
    where the segment is free, and never less than :func:`min_hand_rotation`'s bound (up to the
    sampling).

    Args:
        q_from: (7,) or (B, 7) [rad].
        q_to: (B, 7) or (7,) [rad] (broadcast against q_from).
        samples: points per segment, ≥ 2.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    a, b = np.broadcast_arrays(np.atleast_2d(np.asarray(q_from, dtype=np.float64)),
                               np.atleast_2d(np.asarray(q_to, dtype=np.float64)))
    t = np.linspace(0.0, 1.0, int(samples))[None, :, None]
    rot = eef_pose((a[:, None] + t * (b - a)[:, None]).reshape(-1, 7))[:, :3, :3].reshape(a.shape[0], -1, 3, 3)
    return rotation_angle(rot[:, :-1], rot[:, 1:]).sum(axis=1)
