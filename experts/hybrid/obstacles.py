"""Obstacles packed for the fabric kernel: cuboids and cylinders as flat float64 arrays.

The input is anything with the dataset contract's arrays (:class:`robot.primitives.Obstacles`):
`cuboid_centers (C, 3)`, `cuboid_dims (C, 3)` (full side lengths [m]), `cuboid_quats (C, 4)` (w, x, y, z),
`cylinder_centers (Y, 3)`, `cylinder_radii (Y,)`, `cylinder_heights (Y,)`, `cylinder_quats (Y, 4)`;
cylinder axis = local z. Padding rows (zero size) are dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from robot.transforms import quat_to_matrix


class PackedObstacles(NamedTuple):
    """Obstacles in the base frame.

    Attributes:
        box_centers: (C, 3) [m]; box_rot: (C, 3, 3) `R_box_in_base`; box_half: (C, 3) half sides [m].
        cyl_centers: (Y, 3) [m]; cyl_rot: (Y, 3, 3); cyl_radius: (Y,) [m]; cyl_half_height: (Y,) [m].
    """

    box_centers: np.ndarray
    box_rot: np.ndarray
    box_half: np.ndarray
    cyl_centers: np.ndarray
    cyl_rot: np.ndarray
    cyl_radius: np.ndarray
    cyl_half_height: np.ndarray

    @property
    def count(self) -> int:
        return int(self.box_centers.shape[0] + self.cyl_centers.shape[0])


def _arr(obstacles, name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    value = getattr(obstacles, name, None)
    if value is None:
        return np.zeros((0,) + shape_tail)
    a = np.asarray(value, dtype=np.float64)
    return a.reshape((-1,) + shape_tail)


def pack_obstacles(obstacles) -> PackedObstacles:
    """Pack contract arrays (see the module docstring) into :class:`PackedObstacles`."""
    bc = _arr(obstacles, "cuboid_centers", (3,))
    bd = _arr(obstacles, "cuboid_dims", (3,))
    bq = _arr(obstacles, "cuboid_quats", (4,))
    keep = np.all(bd > 0, axis=1)
    bc, bd, bq = bc[keep], bd[keep], bq[keep]
    cc = _arr(obstacles, "cylinder_centers", (3,))
    cr = _arr(obstacles, "cylinder_radii", ())
    ch = _arr(obstacles, "cylinder_heights", ())
    cq = _arr(obstacles, "cylinder_quats", (4,))
    keep = (cr > 0) & (ch > 0)
    cc, cr, ch, cq = cc[keep], cr[keep], ch[keep], cq[keep]
    return PackedObstacles(
        np.ascontiguousarray(bc),
        np.ascontiguousarray(quat_to_matrix(bq).reshape(-1, 3, 3)),
        np.ascontiguousarray(bd / 2.0),
        np.ascontiguousarray(cc),
        np.ascontiguousarray(quat_to_matrix(cq).reshape(-1, 3, 3)),
        np.ascontiguousarray(cr),
        np.ascontiguousarray(ch / 2.0),
    )
