"""Points on the Panda's surface: sampled once from the visual meshes, moved by batched FK.

The cache holds `num_points` (4096) points on the visual meshes of every link (in their link
frames, so the finger points move with the fingers' opening `finger_width`), allocated to links by mesh area and uniform by area within each mesh, drawn with
`numpy.random.default_rng(seed)`; and `num_gripper_points` (1024) on the hand and fingers alone,
expressed in the right_gripper frame with the fingers at the sampler's `finger_width` (the target
cloud of a training sample). Each call draws a
random subset per sample with the caller's rng, so results are deterministic under that rng.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from robot.constants import FINGER_WIDTH
from robot.kinematics import EEF_INDEX, LINK_NAMES, as_batch, check_finger_width, fk

__all__ = ["RobotPointSampler", "GRIPPER_LINKS", "sample_mesh_points"]

GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@lru_cache(maxsize=1)
def _visual_meshes() -> tuple[tuple[int, np.ndarray], ...]:
    """(link index, triangles (F, 3, 3) in the link frame) per visual mesh."""
    from robot import urdf
    from robot.mesh_cache import visual_triangles

    out = []
    for m in urdf.meshes("visual"):
        tri = visual_triangles(m.filename, m.origin)
        tri.flags.writeable = False
        out.append((LINK_NAMES.index(m.link), tri))
    return tuple(out)


def sample_mesh_points(triangles: list[np.ndarray], n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform by area over several triangle soups (F_i, 3, 3).

    Returns:
        points (n, 3) and the index of the soup each point lies on (n,).
    """
    areas = [0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) for t in triangles]
    all_tri = np.concatenate(triangles)
    all_area = np.concatenate(areas)
    owner = np.repeat(np.arange(len(triangles)), [len(t) for t in triangles])
    face = rng.choice(len(all_tri), size=n, p=all_area / all_area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = all_tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts, owner[face]


@lru_cache(maxsize=8)
def _cache(num_points: int, num_gripper_points: int, seed: int, finger_width: float = FINGER_WIDTH):
    meshes = _visual_meshes()
    rng = np.random.default_rng(seed)
    pts, which = sample_mesh_points([t for _, t in meshes], num_points, rng)
    link = np.array([meshes[i][0] for i in which], dtype=np.int64)
    order = np.argsort(link, kind="stable")
    pts, link = pts[order], link[order]
    # gripper cloud in the right_gripper frame (the hand and fingers are rigid relative to it)
    grip = [(li, t) for li, t in meshes if LINK_NAMES[li] in GRIPPER_LINKS]
    gpts, gwhich = sample_mesh_points([t for _, t in grip], num_gripper_points, rng)
    frames = fk(np.zeros(7), finger_width)
    t_base_in_grip = np.linalg.inv(frames[EEF_INDEX])
    glink = np.array([grip[i][0] for i in gwhich])
    tr = t_base_in_grip @ frames[glink]  # (G, 4, 4) T_link_in_gripper
    gpts = np.einsum("gij,gj->gi", tr[:, :3, :3], gpts) + tr[:, :3, 3]
    for a in (pts, link, gpts):
        a.flags.writeable = False
    return pts, link, gpts


class RobotPointSampler:
    """Surface points of the Panda at configurations and of the floating gripper at poses.

    Args:
        num_points: size of the cached whole-robot cloud (link frames).
        num_gripper_points: size of the cached gripper cloud (right_gripper frame).
        seed: seed of the one-time sampling of the caches.
        finger_width: opening of each finger [m] at which points are placed (the same surface
            samples at every opening: only the finger points move).
    """

    def __init__(self, num_points: int = 4096, num_gripper_points: int = 1024, seed: int = 0, *,
                 finger_width: float = FINGER_WIDTH):
        if num_points < 1 or num_gripper_points < 1:
            raise ValueError(f"num_points and num_gripper_points must be >= 1, got {num_points}, {num_gripper_points}")
        self.num_points = int(num_points)
        self.num_gripper_points = int(num_gripper_points)
        self.seed = int(seed)
        self.finger_width = check_finger_width(finger_width)
        self._pts, self._link, self._gpts = _cache(self.num_points, self.num_gripper_points, self.seed, self.finger_width)
        self._segments = [(int(l), np.nonzero(self._link == l)[0]) for l in np.unique(self._link)]

    def link_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Cached points in their link frames (N, 3) [m] and their index into LINK_NAMES (N,).

        With frames T (B, L, 4, 4) from robot.kinematics.fk or fk_torch, the points in the base
        frame are ``T[:, link, :3, :3] @ p + T[:, link, :3, 3]`` (differentiable in torch).
        Fresh writable copies (torch.as_tensor accepts them without a warning).
        """
        return self._pts.copy(), self._link.copy()

    def gripper_local_points(self) -> np.ndarray:
        """Cached gripper points in the right_gripper frame, (G, 3) [m] (a writable copy)."""
        return self._gpts.copy()

    def _subset(self, b: int, total: int, n: int, rng: np.random.Generator) -> np.ndarray:
        if not 1 <= n <= total:
            raise ValueError(f"n must be in [1, {total}] (the cached cloud), got {n}")
        if n == total:
            return np.broadcast_to(np.arange(total), (b, total))
        return np.argpartition(rng.random((b, total)), n - 1, axis=1)[:, :n]

    def all_points(self, q: np.ndarray) -> np.ndarray:
        """Every cached point at configurations q (B, 7) [rad], base frame, (B, N, 3)."""
        qb, single = as_batch(q)
        frames = fk(qb, self.finger_width)
        out = np.empty((len(qb), self.num_points, 3))
        for link, idx in self._segments:
            t = frames[:, link]
            out[:, idx] = np.einsum("bij,nj->bni", t[:, :3, :3], self._pts[idx]) + t[:, None, :3, 3]
        return out[0] if single else out

    def robot_points(self, q: np.ndarray, n: int = 2048, rng: np.random.Generator | None = None) -> np.ndarray:
        """n random points of the cache per configuration, base frame, (B, n, 3) (or (n, 3) for one q).

        Args:
            q: configurations (B, 7) or (7,) [rad].
            n: points per configuration (a fresh random subset for each row).
            rng: numpy Generator (required for reproducibility; default a fresh unseeded one).
        """
        rng = rng if rng is not None else np.random.default_rng()
        qb, single = as_batch(q)
        allp = self.all_points(qb)
        idx = self._subset(len(qb), self.num_points, n, rng)
        out = np.take_along_axis(allp, idx[..., None], axis=1)
        return out[0] if single else out

    def gripper_points(self, poses: np.ndarray, n: int = 128, rng: np.random.Generator | None = None) -> np.ndarray:
        """n random points of the gripper (hand + fingers) at T_right_gripper_in_base poses (B, 4, 4),
        base frame, (B, n, 3) (or (n, 3) for one pose)."""
        rng = rng if rng is not None else np.random.default_rng()
        t = np.asarray(poses, dtype=np.float64)
        single = t.ndim == 2
        if single:
            t = t[None]
        if t.ndim != 3 or t.shape[1:] != (4, 4):
            raise ValueError(f"poses must have shape (4, 4) or (B, 4, 4), got {np.shape(poses)}")
        if not np.all(np.isfinite(t)):
            raise ValueError("poses contain NaN or inf")
        idx = self._subset(len(t), self.num_gripper_points, n, rng)
        local = self._gpts[idx]  # (B, n, 3)
        out = np.einsum("bij,bnj->bni", t[:, :3, :3], local) + t[:, None, :3, 3]
        return out[0] if single else out
