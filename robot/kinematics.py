"""Forward kinematics of the Panda, batched, in numpy (float64) and torch (differentiable).

Frames: every pose is `T_link_in_base` (the base is panda_link0). For the arm links
panda_link1..panda_link7 the frame's z axis is the axis of the joint that drives it and the frame's
origin lies on that axis, so the geometric Jacobian of a point p on link k is
``J[:, j] = z_j × (p − o_j)`` for j ≤ k (see :func:`point_jacobian`).

The fingers are held at a fixed opening, `finger_width` [m] per finger (the prismatic joint
position, in :data:`FINGER_WIDTH_RANGE`; default :data:`robot.constants.FINGER_WIDTH`, 0.025, the
paper's). Only the two finger frames depend on it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from robot.constants import (
    DOF,
    FINGER_WIDTH,
    RIGHT_GRIPPER_OFFSET_Z,
    RIGHT_GRIPPER_YAW,
)
from robot.transforms import make_pose, rot_z
from robot.urdf import joints as urdf_joints

#: Frames returned by :func:`fk`, in this order (the last is the `right_gripper` tool frame).
LINK_NAMES: tuple[str, ...] = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "right_gripper",
)
EEF_INDEX = LINK_NAMES.index("right_gripper")

#: Allowed finger opening per finger [m]: the URDF limits of panda_finger_joint1/2.
FINGER_WIDTH_RANGE: tuple[float, float] = (0.0, 0.04)


def check_finger_width(finger_width, name: str = "finger_width") -> float:
    """`finger_width` as a float [m] per finger; ValueError unless finite and within FINGER_WIDTH_RANGE."""
    lo, hi = FINGER_WIDTH_RANGE
    try:
        w = float(finger_width)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number [m per finger] in [{lo}, {hi}], got {finger_width!r}") from None
    if not (np.isfinite(w) and lo <= w <= hi):
        raise ValueError(f"{name} must be in [{lo}, {hi}] m per finger, got {finger_width!r}")
    return w


def link_index(name: str) -> int:
    """Index of `name` in :data:`LINK_NAMES`; raises ValueError listing the valid names."""
    try:
        return LINK_NAMES.index(name)
    except ValueError:
        raise ValueError(f"unknown link {name!r}; valid links: {', '.join(LINK_NAMES)}") from None


@lru_cache(maxsize=1)
def _chain() -> tuple[tuple[int, int, str, np.ndarray, np.ndarray, float | None], ...]:
    """(parent index, child index, type, origin 4×4, axis, fixed position or None) per frame.

    The fixed position of the prismatic finger joints is FINGER_WIDTH; :func:`fk` replaces it by
    its `finger_width` argument.
    """
    by_child = {j.child: j for j in urdf_joints()}
    steps = []
    for child in LINK_NAMES[1:-1]:
        j = by_child[child]
        fixed_pos = FINGER_WIDTH if j.type == "prismatic" else None
        steps.append((LINK_NAMES.index(j.parent), LINK_NAMES.index(child), j.type, j.origin, j.axis, fixed_pos))
    tool = make_pose(rot_z(RIGHT_GRIPPER_YAW), np.array([0.0, 0.0, RIGHT_GRIPPER_OFFSET_Z]))
    steps.append((LINK_NAMES.index("panda_link8"), EEF_INDEX, "fixed", tool, np.zeros(3), None))
    revolute = [s for s in steps if s[2] == "revolute"]
    assert len(revolute) == DOF and all(np.allclose(s[4], [0, 0, 1]) for s in revolute), "unexpected URDF"
    return tuple(steps)


@lru_cache(maxsize=1)
def eef_path() -> tuple[tuple[int, str, np.ndarray], ...]:
    """(child index, joint type, origin 4×4) of each step from the base to `right_gripper`, base
    first: the steps of :func:`_chain` on that path (the finger branches left out)."""
    steps = {child: (parent, typ, origin) for parent, child, typ, origin, _, _ in _chain()}
    path, link = [], EEF_INDEX
    while link != 0:
        parent, typ, origin = steps[link]
        path.append((link, typ, origin))
        link = parent
    return tuple(reversed(path))


def as_batch(q: np.ndarray, name: str = "q") -> tuple[np.ndarray, bool]:
    """Validate configurations: returns ((B, 7) float64, was_single). Raises ValueError on bad input."""
    arr = np.asarray(q, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != DOF:
        raise ValueError(f"{name} must have shape (7,) or (B, 7), got {np.shape(q)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr, single


def fk(q: np.ndarray, finger_width: float = FINGER_WIDTH) -> np.ndarray:
    """Every frame of :data:`LINK_NAMES` for a batch of configurations.

    Args:
        q: joint positions [rad], shape (B, 7) or (7,).
        finger_width: opening of each finger [m] (see :func:`check_finger_width`).

    Returns:
        T_link_in_base, shape (B, len(LINK_NAMES), 4, 4) (or (len(LINK_NAMES), 4, 4) for one q).
    """
    qb, single = as_batch(q)
    width = check_finger_width(finger_width)
    b = qb.shape[0]
    out = np.empty((b, len(LINK_NAMES), 4, 4))
    out[:, 0] = np.eye(4)
    ji = 0
    for parent, child, typ, origin, axis, fixed_pos in _chain():
        t = out[:, parent] @ origin
        if typ == "revolute":
            c, s = np.cos(qb[:, ji]), np.sin(qb[:, ji])
            ji += 1
            rz = np.zeros((b, 4, 4))
            rz[:, 0, 0] = c
            rz[:, 0, 1] = -s
            rz[:, 1, 0] = s
            rz[:, 1, 1] = c
            rz[:, 2, 2] = 1
            rz[:, 3, 3] = 1
            t = t @ rz
        elif typ == "prismatic":
            t = t.copy()
            t[:, :3, 3] += t[:, :3, :3] @ (axis * width)
        out[:, child] = t
    return out[0] if single else out


def eef_pose(q: np.ndarray) -> np.ndarray:
    """`right_gripper` poses in the base frame, (B, 4, 4) (or (4, 4) for one q)."""
    frames = fk(q)
    return frames[..., EEF_INDEX, :, :]


def point_jacobian(frames: np.ndarray, link: int, points: np.ndarray) -> np.ndarray:
    """Positional Jacobians of points rigidly attached to frame `link`.

    Args:
        frames: output of :func:`fk`, (B, L, 4, 4).
        link: index into LINK_NAMES of the frame the points move with.
        points: positions in the base frame, (B, P, 3).

    Returns:
        d p / d q, shape (B, P, 3, 7); columns of joints after `link` are zero.
    """
    n_joints = min(link, DOF)  # joints 1..n_joints move the link (link8 onwards: all seven)
    z = frames[:, 1 : n_joints + 1, :3, 2]  # (B, n, 3)
    o = frames[:, 1 : n_joints + 1, :3, 3]
    jac = np.zeros(points.shape[:2] + (3, DOF))
    diff = points[:, :, None, :] - o[:, None, :, :]  # (B, P, n, 3)
    jac[..., :n_joints] = np.swapaxes(np.cross(z[:, None], diff), -1, -2)
    return jac


def eef_jacobian(q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of `right_gripper` in the base frame, (B, 6, 7): rows (v_xyz, ω_xyz)."""
    qb, _ = as_batch(q)
    return eef_jacobian_of(fk(qb))


def eef_jacobian_of(frames: np.ndarray) -> np.ndarray:
    """:func:`eef_jacobian` from the frames (B, L, 4, 4) :func:`fk` gave (the pose is
    frames[:, EEF_INDEX]: one FK for both)."""
    p = frames[:, EEF_INDEX, :3, 3][:, None]
    jv = point_jacobian(frames, EEF_INDEX, p)[:, 0]
    jw = np.swapaxes(frames[:, 1 : DOF + 1, :3, 2], -1, -2)
    return np.concatenate([jv, jw], axis=1)


def fk_torch(q, finger_width: float = FINGER_WIDTH):
    """Differentiable torch FK: q (B, 7) tensor -> T_link_in_base (B, len(LINK_NAMES), 4, 4).

    Same frames and order as :func:`fk` (fingers at `finger_width` [m] each); dtype and device
    follow `q`.
    """
    import torch

    width = check_finger_width(finger_width)
    if q.ndim != 2 or q.shape[1] != DOF:
        raise ValueError(f"q must have shape (B, 7), got {tuple(q.shape)}")
    b = q.shape[0]
    frames = [torch.eye(4, dtype=q.dtype, device=q.device).expand(b, 4, 4)]
    ji = 0
    chain = _chain()
    index_of = {0: 0}
    for parent, child, typ, origin, axis, fixed_pos in chain:
        o = torch.as_tensor(origin, dtype=q.dtype, device=q.device)
        t = frames[index_of[parent]] @ o
        if typ == "revolute":
            c, s = torch.cos(q[:, ji]), torch.sin(q[:, ji])
            ji += 1
            zero, one = torch.zeros_like(c), torch.ones_like(c)
            rz = torch.stack(
                [
                    torch.stack([c, -s, zero, zero], -1),
                    torch.stack([s, c, zero, zero], -1),
                    torch.stack([zero, zero, one, zero], -1),
                    torch.stack([zero, zero, zero, one], -1),
                ],
                -2,
            )
            t = t @ rz
        elif typ == "prismatic":
            shift = torch.eye(4, dtype=q.dtype, device=q.device).clone()
            shift[:3, 3] = torch.as_tensor(axis * width, dtype=q.dtype, device=q.device)
            t = t @ shift
        index_of[child] = len(frames)
        frames.append(t)
    return torch.stack(frames, dim=1)
