"""The Panda's kinematic chain as flat arrays, and a numba forward kinematics over it.

:func:`chain_arrays` reads the chain once from :mod:`robot.urdf` and :func:`robot.kinematics.fk`
(the origin of every frame relative to its parent at q = 0), so this FK reproduces
:func:`robot.kinematics.fk` for one configuration without Python overhead per call. Frames are
ordered as :data:`robot.kinematics.LINK_NAMES`; every pose is `T_link_in_base`.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit

from robot.constants import DOF, FINGER_WIDTH
from robot.kinematics import EEF_INDEX, LINK_NAMES, check_finger_width, fk
from robot.transforms import invert
from robot.urdf import joints as urdf_joints


class Chain(NamedTuple):
    """Flat kinematic chain.

    Attributes:
        parents: (F,) int64, parent frame of each frame (−1 for the base).
        origins: (F, 4, 4) `T_frame_in_parent` at q = 0.
        joint_of: (F,) int64, the revolute joint (0..6) that rotates the frame about its z, else −1.
        eef: index of `right_gripper`.
    """

    parents: np.ndarray
    origins: np.ndarray
    joint_of: np.ndarray
    eef: int


def chain_arrays(finger_width: float = FINGER_WIDTH) -> Chain:
    """The chain of :data:`robot.kinematics.LINK_NAMES` (read-only arrays), the finger frames
    placed at `finger_width` [m] per finger (robot.kinematics.FINGER_WIDTH_RANGE)."""
    return _chain_arrays(check_finger_width(finger_width))


@lru_cache(maxsize=8)
def _chain_arrays(finger_width: float) -> Chain:
    by_child = {j.child: j for j in urdf_joints()}
    n = len(LINK_NAMES)
    parents = np.full(n, -1, dtype=np.int64)
    joint_of = np.full(n, -1, dtype=np.int64)
    frames0 = fk(np.zeros(DOF), finger_width)
    origins = np.empty((n, 4, 4))
    origins[0] = np.eye(4)
    revolute = 0
    for i, name in enumerate(LINK_NAMES[1:], start=1):
        parent = by_child[name].parent if name in by_child else "panda_link8"
        parents[i] = LINK_NAMES.index(parent)
        origins[i] = invert(frames0[parents[i]]) @ frames0[i]
        if name in by_child and by_child[name].type == "revolute":
            joint_of[i] = revolute
            revolute += 1
    assert revolute == DOF and all(parents[i] < i for i in range(1, n)), "unexpected chain order"
    for a in (parents, origins, joint_of):
        a.flags.writeable = False
    return Chain(parents, origins, joint_of, EEF_INDEX)


@njit(cache=True, fastmath=False)
def fk_into(q, parents, origins, joint_of, out):  # pragma: no cover - compiled
    """Frames (F, 4, 4) of one configuration q (7,) written into `out`."""
    n = parents.shape[0]
    for a in range(4):
        for b in range(4):
            out[0, a, b] = 1.0 if a == b else 0.0
    for f in range(1, n):
        p = parents[f]
        for a in range(4):
            for b in range(4):
                s = 0.0
                for k in range(4):
                    s += out[p, a, k] * origins[f, k, b]
                out[f, a, b] = s
        j = joint_of[f]
        if j >= 0:
            c = np.cos(q[j])
            sn = np.sin(q[j])
            for a in range(3):
                x = out[f, a, 0]
                y = out[f, a, 1]
                out[f, a, 0] = c * x + sn * y
                out[f, a, 1] = -sn * x + c * y


@njit(cache=True)
def point_jacobian_into(frames, frame_joints, p, out):  # pragma: no cover - compiled
    """Positional Jacobian (3, 7) of a point p (3,) moved by joints 0..frame_joints−1.

    Joint j rotates about the z axis of frame j+1 through its origin: column j is z × (p − o).
    """
    for j in range(7):
        if j < frame_joints:
            z0 = frames[j + 1, 0, 2]
            z1 = frames[j + 1, 1, 2]
            z2 = frames[j + 1, 2, 2]
            d0 = p[0] - frames[j + 1, 0, 3]
            d1 = p[1] - frames[j + 1, 1, 3]
            d2 = p[2] - frames[j + 1, 2, 3]
            out[0, j] = z1 * d2 - z2 * d1
            out[1, j] = z2 * d0 - z0 * d2
            out[2, j] = z0 * d1 - z1 * d0
        else:
            out[0, j] = 0.0
            out[1, j] = 0.0
            out[2, j] = 0.0


def joints_moving(frame: int) -> int:
    """How many of the 7 joints move frame `frame` (index into LINK_NAMES)."""
    return int(min(frame, DOF))
