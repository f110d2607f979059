"""Oriented boxes as volumes: construction from bounds, rigid transforms, containment, sampling.

A *support volume* is where a target's hand must end (a cubby hole, an open drawer's interior); a
*negative volume* is where it must not (the other holes / drawers). Both are :class:`Cuboid`s in
the robot base frame.
"""

from __future__ import annotations

import numpy as np

from robot.transforms import matrix_to_quat, quat_to_matrix
from scenes.primitives import Cuboid

__all__ = ["box_from_bounds", "transform_cuboid", "contains", "sample_in", "shrink"]


def box_from_bounds(lo, hi, transform: np.ndarray | None = None) -> Cuboid:
    """The axis-aligned box [lo, hi] (each (3,) [m]) of a frame, mapped to the base frame by
    `transform` (T_frame_in_base (4, 4); identity if None)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if np.any(hi < lo):
        raise ValueError(f"box bounds must satisfy lo <= hi, got lo={lo.tolist()} hi={hi.tolist()}")
    box = Cuboid(center=(lo + hi) / 2, dims=hi - lo)
    return box if transform is None else transform_cuboid(box, transform)


def transform_cuboid(box: Cuboid, transform: np.ndarray) -> Cuboid:
    """`box` (given in a frame F) expressed in the base frame, with T_F_in_base = `transform` (4, 4)."""
    t = np.asarray(transform, dtype=np.float64)
    rot = t[:3, :3] @ quat_to_matrix(box.quat)
    return Cuboid(center=t[:3, :3] @ box.center + t[:3, 3], dims=box.dims, quat=matrix_to_quat(rot))


def contains(box: Cuboid, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Whether points (N, 3) or (3,) [m, base frame] lie inside `box` by at least `margin` [m]
    on every side (margin < 0 admits points up to |margin| outside). Returns bool (N,) or a bool."""
    p = np.asarray(points, dtype=np.float64)
    single = p.ndim == 1
    p = p.reshape(-1, 3)
    local = (p - box.center) @ quat_to_matrix(box.quat)
    inside = np.all(np.abs(local) <= box.dims / 2 - margin, axis=-1)
    return bool(inside[0]) if single else inside


def shrink(box: Cuboid, margin) -> Cuboid | None:
    """`box` with every face moved inwards by `margin` [m] (scalar or (3,)); None if nothing is left."""
    dims = box.dims - 2 * np.broadcast_to(np.asarray(margin, dtype=np.float64), (3,))
    if np.any(dims < 0):
        return None
    return Cuboid(center=box.center, dims=dims, quat=box.quat)


def sample_in(box: Cuboid, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points uniform inside `box`, base frame, (n, 3)."""
    local = (rng.random((n, 3)) - 0.5) * box.dims
    return local @ quat_to_matrix(box.quat).T + box.center
