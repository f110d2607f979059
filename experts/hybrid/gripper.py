"""Batched collision check of the floating gripper (hand + fingers) for the SE(3) planner.

The gripper's collision spheres (the committed sphere model's `panda_hand`, `panda_leftfinger`,
`panda_rightfinger` spheres, fingers at the checker's `finger_width`, default FINGER_WIDTH) are
expressed once in the `right_gripper`
frame; a batch of poses `T_gripper_in_base` (B, 4, 4) is checked against every packed obstacle in
one compiled call.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from experts.hybrid.leaves import box_distance, cylinder_distance, transform_point
from experts.hybrid.obstacles import pack_obstacles
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG, data_path
from robot.kinematics import EEF_INDEX, LINK_NAMES, fk
from robot.transforms import invert

GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@lru_cache(maxsize=8)
def gripper_spheres(name: str = "panda_spheres.json", finger_width: float = FINGER_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """Centres (G, 3) in the `right_gripper` frame [m] and radii (G,) [m] of the gripper spheres
    (fingers open by `finger_width` [m] each)."""
    import json

    with open(data_path(name)) as fh:
        spheres = [s for s in json.load(fh)["spheres"] if s["link"] in GRIPPER_LINKS]
    frames = fk(np.asarray(NEUTRAL_CONFIG), finger_width)
    t_base_in_gripper = invert(frames[EEF_INDEX])
    centers = np.empty((len(spheres), 3))
    for i, s in enumerate(spheres):
        t_link_in_gripper = t_base_in_gripper @ frames[LINK_NAMES.index(s["link"])]
        centers[i] = t_link_in_gripper[:3, :3] @ np.asarray(s["center"]) + t_link_in_gripper[:3, 3]
    radii = np.array([s["radius"] for s in spheres], dtype=np.float64)
    centers.flags.writeable = False
    radii.flags.writeable = False
    return centers, radii


class GripperChecker:
    """Collision of the floating gripper against one scene's obstacles.

    Args:
        obstacles: anything with the contract's obstacle arrays.
        margin: extra clearance required [m] (a pose closer than this counts as a collision).
        taper_points: (K, 3) positions [m] (the start and goal of a plan) near which the required
            margin tapers linearly to 0 within `taper_radius`, so end poses that sit closer than
            `margin` to an obstacle (a target deep in a pocket) stay reachable.
        taper_radius: [m].
        finger_width: opening of each finger [m].
    """

    def __init__(self, obstacles, margin: float = 0.0, taper_points=None, taper_radius: float = 0.1, *,
                 finger_width: float = FINGER_WIDTH):
        self.obstacles = pack_obstacles(obstacles)
        self.centers, self.radii = gripper_spheres(finger_width=float(finger_width))
        self.margin = float(margin)
        self.taper_points = None if taper_points is None else np.asarray(taper_points, dtype=np.float64).reshape(-1, 3)
        self.taper_radius = float(taper_radius)

    def required_margin(self, poses: np.ndarray) -> np.ndarray:
        """Clearance required per pose (B,) [m]."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        if self.taper_points is None or self.margin == 0.0:
            return np.full(poses.shape[0], self.margin)
        d = np.linalg.norm(poses[:, None, :3, 3] - self.taper_points[None], axis=-1).min(axis=1)
        return self.margin * np.clip(d / self.taper_radius, 0.0, 1.0)

    def clearance(self, poses: np.ndarray) -> np.ndarray:
        """Smallest sphere-obstacle distance (signed distance − radius) [m] per pose (B,)."""
        poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4))
        ob = self.obstacles
        out = np.empty(poses.shape[0])
        _clearance(
            poses, self.centers, self.radii,
            ob.box_centers, ob.box_rot, ob.box_half, ob.cyl_centers, ob.cyl_rot, ob.cyl_radius, ob.cyl_half_height,
            out,
        )
        return out

    def gripper_collision(self, poses: np.ndarray) -> np.ndarray:
        """True where the gripper at `T_gripper_in_base` (B, 4, 4) touches an obstacle, bool (B,)."""
        return self.clearance(poses) < self.required_margin(poses)

    def state_collision(self, x: float, y: float, z: float, qw: float, qx: float, qy: float, qz: float) -> bool:
        """:meth:`gripper_collision` of one pose given as position [m] and quaternion (w, x, y, z)
        (normalised here, as robot.transforms.quat_to_matrix does), in one compiled call: the same
        arithmetic as ``gripper_collision(make_pose(quat_to_matrix(q), p)[None])[0]`` (the SE(3)
        planner's single-state validity callback)."""
        ob = self.obstacles
        taper = _NO_TAPER if self.taper_points is None else self.taper_points
        return bool(_state_collides(
            x, y, z, qw, qx, qy, qz, self.centers, self.radii,
            ob.box_centers, ob.box_rot, ob.box_half, ob.cyl_centers, ob.cyl_rot, ob.cyl_radius, ob.cyl_half_height,
            self.margin, taper, self.taper_radius,
        ))


_NO_TAPER = np.empty((0, 3))
_NO_TAPER.flags.writeable = False


@njit(cache=True)
def _state_collides(x, y, z, qw, qx, qy, qz, centers, radii, box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh,
                    margin, taper, taper_radius):  # pragma: no cover - compiled
    """One pose's clearance < required margin; the operations (and their order) of quat_to_matrix,
    make_pose, _clearance and GripperChecker.required_margin, so the same bits."""
    n = np.sqrt(((qw * qw + qx * qx) + qy * qy) + qz * qz)
    w, a, b, c = qw / n, qx / n, qy / n, qz / n
    pose = np.zeros((1, 4, 4))
    t = pose[0]
    t[0, 0] = 1 - 2 * (b * b + c * c)
    t[0, 1] = 2 * (a * b - c * w)
    t[0, 2] = 2 * (a * c + b * w)
    t[1, 0] = 2 * (a * b + c * w)
    t[1, 1] = 1 - 2 * (a * a + c * c)
    t[1, 2] = 2 * (b * c - a * w)
    t[2, 0] = 2 * (a * c - b * w)
    t[2, 1] = 2 * (b * c + a * w)
    t[2, 2] = 1 - 2 * (a * a + b * b)
    t[0, 3], t[1, 3], t[2, 3], t[3, 3] = x, y, z, 1.0
    out = np.empty(1)
    _clearance(pose, centers, radii, box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh, out)
    required = margin
    if taper.shape[0] > 0 and margin != 0.0:
        d = np.inf
        for k in range(taper.shape[0]):
            dx, dy, dz = x - taper[k, 0], y - taper[k, 1], z - taper[k, 2]
            dk = np.sqrt((dx * dx + dy * dy) + dz * dz)
            if dk < d:
                d = dk
        f = d / taper_radius
        required = margin * min(max(f, 0.0), 1.0)
    return out[0] < required


@njit(cache=True)
def _clearance(poses, centers, radii, box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh, out):  # pragma: no cover
    n_box = box_c.shape[0]
    n_cyl = cyl_c.shape[0]
    for b in range(poses.shape[0]):
        best = 1e9
        for s in range(centers.shape[0]):
            p0, p1, p2 = transform_point(poses, b, centers, s)
            for o in range(n_box):
                d = box_distance(p0, p1, p2, box_c, box_r, box_h, o)[0] - radii[s]
                if d < best:
                    best = d
            for o in range(n_cyl):
                d = cylinder_distance(p0, p1, p2, cyl_c, cyl_r, cyl_rad, cyl_hh, o)[0] - radii[s]
                if d < best:
                    best = d
        out[b] = best
