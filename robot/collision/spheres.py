"""The sphere model of the Panda and a fast batched collision checker built on it.

The model (robot/data/panda_spheres.json) is fitted by `python -m robot.fit_spheres` so that each
link's spheres contain the convex hull of that link's URDF collision mesh: a configuration whose
spheres are free of every obstacle is free for the mesh checkers too (the env check is
conservative). Frames: sphere centres are stored in link frames and returned in the base frame.

Finger opening: each finger's spheres are fitted in that finger's link frame, so they move with the
prismatic joints; a checker built with ``finger_width=w`` (0–0.04 m per finger, default
FINGER_WIDTH = 0.025) places the finger frames at w and stays conservative at every opening.

``mesh_fingers=True`` (off by default): a configuration whose only spheres in contact with an
obstacle are finger spheres is decided by the mesh ensemble (``CollisionEnsemble``, mode "any",
built on first need) instead, free only with at least ``mesh_fingers_clearance_m`` (2 mm) of mesh
clearance. The finger spheres reach up to 11 mm beyond the finger hulls, too
much for open-finger grasps whose pads sit a few mm from the object; with the refinement the env
answer is still "free only if both mesh checkers say free" wherever a sphere touches, so
sphere-free-or-refined implies mesh-free and the screening of experts.verify stays exact.

Self collision: sphere pairs on links in :data:`SELF_COLLISION_IGNORE` are never tested (pairs on
the same link, adjacent links, the rigid gripper, link6 with the gripper as in the reference, and
link5-link7, whose spheres overlap at the neutral configuration; see docs/collision.md). So the
sphere self check is fast but not a substitute for the mesh checkers' self check.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot.collision import _kernels as K
from robot.collision.pairs import SPHERE_SELF_COLLISION_IGNORE
from robot.collision.row_memo import RowMemo
from robot.constants import FINGER_WIDTH, data_path
from robot.kinematics import EEF_INDEX, LINK_NAMES, as_batch, check_finger_width, fk
from robot.primitives import Obstacles

__all__ = ["SphereModel", "SphereChecker", "SELF_COLLISION_IGNORE", "GRIPPER_LINKS", "MODEL_FILE"]

MODEL_FILE = "panda_spheres.json"

#: Links that make up the floating gripper (hand and both fingers).
GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")

#: Link pairs whose spheres are not tested against each other (see robot.collision.pairs).
SELF_COLLISION_IGNORE = SPHERE_SELF_COLLISION_IGNORE


@lru_cache(maxsize=8)
def _chain_arrays(finger_width: float = FINGER_WIDTH):
    """The kinematic chain of robot.kinematics as arrays for the numba FK (frames up to the fingers),
    the finger joints shifted by `finger_width` [m]."""
    from robot.urdf import joints

    by_child = {j.child: j for j in joints()}
    parents, children, kinds, origins, shifts = [], [], [], [], []
    for child in LINK_NAMES[1:EEF_INDEX]:
        j = by_child[child]
        parents.append(LINK_NAMES.index(j.parent))
        children.append(LINK_NAMES.index(child))
        kinds.append({"fixed": K.KIND_FIXED, "revolute": K.KIND_REVOLUTE, "prismatic": K.KIND_PRISMATIC}[j.type])
        origins.append(j.origin)
        shifts.append(j.axis * finger_width if j.type == "prismatic" else np.zeros(3))
    return (
        np.array(parents, dtype=np.int64),
        np.array(children, dtype=np.int64),
        np.array(kinds, dtype=np.int64),
        np.ascontiguousarray(origins, dtype=np.float64),
        np.ascontiguousarray(shifts, dtype=np.float64),
    )


def _primitive_arrays(obstacles: Obstacles):
    """Pack obstacles into the kernel arrays (kind, centre, rotation, size, bound radius)."""
    c, y = obstacles.num_cuboids, obstacles.num_cylinders
    n = c + y
    kind = np.zeros(n, dtype=np.int64)
    kind[c:] = K.PRIM_CYLINDER
    centre = np.zeros((n, 3))
    rot = np.zeros((n, 3, 3))
    size = np.zeros((n, 3))
    bound = np.zeros(n)
    if c:
        centre[:c] = obstacles.cuboid_centers
        rot[:c] = obstacles.cuboid_rotations
        size[:c] = obstacles.cuboid_dims / 2
        bound[:c] = np.linalg.norm(obstacles.cuboid_dims / 2, axis=1)
    if y:
        centre[c:] = obstacles.cylinder_centers
        rot[c:] = obstacles.cylinder_rotations
        size[c:, 0] = obstacles.cylinder_radii
        size[c:, 1] = obstacles.cylinder_heights / 2
        bound[c:] = np.hypot(obstacles.cylinder_radii, obstacles.cylinder_heights / 2)
    return kind, np.ascontiguousarray(centre), np.ascontiguousarray(rot), np.ascontiguousarray(size), bound


@dataclass(frozen=True, eq=False)
class SphereModel:
    """Spheres of the Panda: centres (S, 3) in their link frames, radii (S,) [m], link (S,) index
    into robot.kinematics.LINK_NAMES. Spheres are sorted by link."""

    centers_local: np.ndarray
    radii: np.ndarray
    link: np.ndarray

    @classmethod
    def load(cls, path=None) -> "SphereModel":
        """Read the committed model (robot/data/panda_spheres.json) or `path`."""
        return _load_model(str(path or data_path(MODEL_FILE)))

    def __len__(self) -> int:
        return len(self.radii)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Link name of each sphere, (S,)."""
        return tuple(LINK_NAMES[i] for i in self.link)

    def indices(self, links) -> np.ndarray:
        """Indices of the spheres on the named links."""
        wanted = {LINK_NAMES.index(n) for n in links}
        return np.array([i for i, l in enumerate(self.link) if l in wanted], dtype=np.int64)

    def sphere_centers(self, q: np.ndarray, finger_width: float = FINGER_WIDTH) -> np.ndarray:
        """Sphere centres in the base frame, (B, S, 3), for configurations q (B, 7) [rad] with the
        fingers open by `finger_width` [m] each."""
        qb, single = as_batch(q)
        chain = _chain_arrays(check_finger_width(finger_width))
        out = K.sphere_centres(qb, len(LINK_NAMES), *chain, self.link, self.centers_local)
        return out[0] if single else out

    def sphere_centers_from_frames(self, frames: np.ndarray) -> np.ndarray:
        """Sphere centres (B, S, 3) from robot.kinematics.fk frames (B, L, 4, 4)."""
        t = frames[:, self.link]  # (B, S, 4, 4)
        return np.einsum("bsij,sj->bsi", t[..., :3, :3], self.centers_local) + t[..., :3, 3]


@lru_cache(maxsize=4)
def _load_model(path: str) -> SphereModel:
    with open(path) as f:
        data = json.load(f)
    spheres = data["spheres"]
    link = np.array([LINK_NAMES.index(s["link"]) for s in spheres], dtype=np.int64)
    order = np.argsort(link, kind="stable")
    centres = np.array([s["center"] for s in spheres], dtype=np.float64)[order]
    radii = np.array([s["radius"] for s in spheres], dtype=np.float64)[order]
    for arr in (centres, radii, link):
        arr.flags.writeable = False
    link = link[order]
    link.flags.writeable = False
    return SphereModel(np.ascontiguousarray(centres), radii, link)


def _groups(model: SphereModel, idx: np.ndarray):
    """Contiguous groups (by link) of the spheres idx: start offsets (G+1,), bound radii (G,)."""
    links = model.link[idx]
    starts = [0] + [i for i in range(1, len(links)) if links[i] != links[i - 1]] + [len(links)]
    bounds = []
    for a, b in zip(starts[:-1], starts[1:]):
        c = model.centers_local[idx[a:b]]
        m = c.mean(axis=0)
        bounds.append(float(np.max(np.linalg.norm(c - m, axis=1) + model.radii[idx[a:b]])))
    return np.array(starts, dtype=np.int64), np.array(bounds)


@lru_cache(maxsize=16)
def _self_tables(model: SphereModel, self_collision_ignore: frozenset):
    """(all sphere indices (S,), link groups (start (G+1,), bound (G,)), the self-tested sphere pairs
    grouped by link pair (ga, gb, pair start, pa, pb), for the kernels' link-level culling) of a model
    and ignore set: obstacle-independent, so built once per process and shared by every scene's
    checkers (never written)."""
    idx = np.arange(len(model), dtype=np.int64)
    groups = _groups(model, idx)
    names = model.link_names
    starts = groups[0]
    ga, gb, pstart, pa, pb = [], [], [0], [], []
    for g1 in range(len(starts) - 1):
        for g2 in range(g1 + 1, len(starts) - 1):
            n1, n2 = names[starts[g1]], names[starts[g2]]
            if frozenset((n1, n2)) in self_collision_ignore:
                continue
            ga.append(g1)
            gb.append(g2)
            for i in range(starts[g1], starts[g1 + 1]):
                for j in range(starts[g2], starts[g2 + 1]):
                    pa.append(i)
                    pb.append(j)
            pstart.append(len(pa))
    pairs = (np.array(ga, dtype=np.int64), np.array(gb, dtype=np.int64), np.array(pstart, dtype=np.int64),
             np.array(pa, dtype=np.int64), np.array(pb, dtype=np.int64))
    return idx, groups, pairs


@lru_cache(maxsize=16)
def _grip_tables(model: SphereModel, finger_width: float):
    """(gripper sphere indices (G,), their centres (G, 3) in the right_gripper frame with the fingers
    at `finger_width` [m], their link groups) of a model, shared like :func:`_self_tables`."""
    grip = model.indices(GRIPPER_LINKS)
    frames = fk(np.zeros(7), finger_width)
    t_base_in_grip = np.linalg.inv(frames[EEF_INDEX])
    t = t_base_in_grip @ frames[model.link[grip]]
    local = np.einsum("sij,sj->si", t[:, :3, :3], model.centers_local[grip]) + t[:, :3, 3]
    return grip, local, _groups(model, grip)


class SphereChecker:
    """Batched collision checks of the sphere model against a scene's obstacles.

    Args:
        obstacles: the scene (base frame).
        model: a SphereModel (default: the committed one).
        self_collision_ignore: link pairs never tested for self collision.
        finger_width: opening of each finger [m], in robot.kinematics.FINGER_WIDTH_RANGE.
        mesh_fingers: decide configurations where only finger spheres touch an obstacle by the mesh
            ensemble (see the module docstring); env_collision and in_collision only.
        mesh_fingers_clearance_m: with mesh_fingers, such a configuration is free only if the
            meshes are free and pybullet's mesh distance is at least this [m] (default 2 mm: the
            50-step output is checked along its chords, a curve checked at zero slack clips them).
        ensemble_factory: with mesh_fingers, a zero-argument callable returning the scene's
            CollisionEnsemble (same obstacles and finger width), called on first need, so that one
            ensemble per scene serves every checker (robot.collision.scene_checks.SceneCheckers);
            None builds a private one.
    """

    def __init__(self, obstacles: Obstacles, model: SphereModel | None = None,
                 self_collision_ignore: frozenset = SELF_COLLISION_IGNORE, *,
                 finger_width: float = FINGER_WIDTH, mesh_fingers: bool = False,
                 mesh_fingers_clearance_m: float = 0.002, ensemble_factory=None):
        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be robot.primitives.Obstacles, got {type(obstacles).__name__}")
        self.obstacles = obstacles
        self.finger_width = check_finger_width(finger_width)
        self.mesh_fingers = bool(mesh_fingers)
        if not 0.0 <= mesh_fingers_clearance_m <= 0.01:
            raise ValueError(f"mesh_fingers_clearance_m must be in [0, 0.01] m, got {mesh_fingers_clearance_m!r}")
        self.mesh_fingers_clearance_m = float(mesh_fingers_clearance_m)
        self._taper = None
        self._mesh = None
        self._mesh_factory = ensemble_factory
        self._chain = None
        self._fused = None
        # rows of sphere_distances(q, cap) by cap and configuration: the motion certificates of one
        # scene (smoothing's, verification's probe and stages) ask for the same configurations
        self._capped_rows = RowMemo(limit=20_000)
        self.model = model or SphereModel.load()
        self._prims = _primitive_arrays(obstacles)
        self._all, self._groups, self._pairs = _self_tables(self.model, frozenset(self_collision_ignore))
        # the gripper's spheres, rigidly expressed in the right_gripper frame
        self._grip, self._grip_local, self._grip_groups = _grip_tables(self.model, self.finger_width)

    @property
    def radii(self) -> np.ndarray:
        """Sphere radii (S,) [m]."""
        return self.model.radii

    @property
    def num_self_pairs(self) -> int:
        return len(self._pairs[3])

    @property
    def self_pair_groups(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The self-tested sphere pairs grouped by link pair: ``(links, start, a, b)`` with links
        (G, 2) the LINK_NAMES rows of each tested link pair, start (G+1,) offsets into the sphere
        index arrays a, b (P,) (group g holds the pairs start[g]:start[g+1])."""
        ga, gb, start, pa, pb = self._pairs
        first = self._groups[0][:-1]
        links = np.stack([self.model.link[first[ga]], self.model.link[first[gb]]], axis=1).reshape(-1, 2)
        return links, start, pa, pb

    def _centres(self, qb: np.ndarray) -> np.ndarray:
        """Centres (B, S, 3) for validated configurations qb (B, 7) (the kernel straight away: the
        planners call this once per sampled state, where the checks of SphereModel.sphere_centers
        cost as much as the kernel)."""
        if self._chain is None:
            self._chain = _chain_arrays(self.finger_width)
        return K.sphere_centres(qb, len(LINK_NAMES), *self._chain, self.model.link, self.model.centers_local)

    def sphere_centers(self, q: np.ndarray) -> np.ndarray:
        """(B, S, 3) sphere centres in the base frame for q (B, 7)."""
        return self._centres(as_batch(q)[0])

    def _finger_refine(self, qb: np.ndarray, c: np.ndarray, hit: np.ndarray) -> np.ndarray:
        """With mesh_fingers: rows of `hit` (env hits of configurations qb, centres c) where only
        finger spheres penetrate are replaced by the mesh ensemble's answer (mode "any", and
        pybullet's distance below mesh_fingers_clearance_m counts as a hit)."""
        if not self.mesh_fingers or not hit.any():
            return hit
        idx = np.flatnonzero(hit)
        d, _ = K.sphere_distance(np.ascontiguousarray(c[idx]), self.model.radii, *self._prims, False)
        finger = np.isin(self.model.link, [LINK_NAMES.index(n) for n in GRIPPER_LINKS[1:]])
        only = ~np.any((d < 0) & ~finger, axis=1)
        if only.any():
            if self._mesh is None:
                from robot.collision.ensemble import CollisionEnsemble

                make = self._mesh_factory or (lambda: CollisionEnsemble(self.obstacles, finger_width=self.finger_width))
                self._mesh = make()
            sub = qb[idx[only]]
            gap = np.full(len(sub), self.mesh_fingers_clearance_m)
            if self._taper is not None:
                ends, radius = self._taper
                near_end = np.abs(sub[:, None, :] - ends[None]).max(axis=2).min(axis=1)
                gap *= np.clip(near_end / radius, 0.0, 1.0)
            # pybullet's true-surface distance below the gap (negative: penetration) is a hit; the
            # rest is a hit if FCL reports an intersection: the ensemble's "any", plus the clearance
            out = self._mesh.pybullet.min_distance(sub, max_distance=float(gap.max())) < gap
            rest = ~out
            if rest.any():
                out[rest] = self._mesh.fcl.env_collision(sub[rest])
            hit[idx[only]] = out
        return hit

    def taper_clearance_near(self, configs: np.ndarray | None, radius_rad: float = 0.1) -> None:
        """With mesh_fingers: the required mesh clearance tapers linearly to 0 within `radius_rad`
        (max joint difference) of `configs` (K, 7) [rad] (a plan's start and goals, which may sit
        closer than the clearance to the object they grasp); None removes the taper."""
        if configs is None:
            self._taper = None
            return
        ends = np.atleast_2d(np.asarray(configs, dtype=np.float64))
        if ends.ndim != 2 or ends.shape[1] != 7 or not np.all(np.isfinite(ends)) or not radius_rad > 0:
            raise ValueError(f"taper configs must be finite (K, 7) and radius_rad > 0, got {np.shape(configs)}, {radius_rad!r}")
        self._taper = (ends, float(radius_rad))

    def env_collision(self, q: np.ndarray) -> np.ndarray:
        """True where a sphere penetrates an obstacle: sdf(centre) < radius. q (B, 7) -> bool (B,).
        (With mesh_fingers, finger-only contacts are decided by the meshes.)"""
        qb, single = as_batch(q)
        c = self._centres(qb)
        out = self._finger_refine(qb, c, K.env_any(c, self.model.radii, *self._groups, *self._prims))
        return out[0] if single else out

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        """True where two spheres on non-ignored link pairs overlap. q (B, 7) -> bool (B,)."""
        qb, single = as_batch(q)
        c = self._centres(qb)
        out = K.pairs_overlap(c, self.model.radii, *self._groups, *self._pairs)
        return out[0] if single else out

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """env_collision or self_collision, bool (B,)."""
        qb, single = as_batch(q)
        c = self._centres(qb)
        out = K.pairs_overlap(c, self.model.radii, *self._groups, *self._pairs)
        free = ~out
        if free.any():
            cf = np.ascontiguousarray(c[free])
            out[free] = self._finger_refine(qb[free], cf, K.env_any(cf, self.model.radii, *self._groups, *self._prims))
        return out[0] if single else out

    def _fused_args(self) -> tuple:
        """The chain, sphere and primitive arrays of the fused kernels (``_kernels.free_rows``), built once."""
        if self._fused is None:
            if self._chain is None:
                self._chain = _chain_arrays(self.finger_width)
            self._fused = (len(LINK_NAMES), *self._chain, self.model.link, self.model.centers_local,
                           self.model.radii, *self._groups, *self._pairs, *self._prims)
        return self._fused

    def free(self, q: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Within [low, high] per joint and not :meth:`in_collision`, bool (B,), for q (B, 7) [rad].

        One fused kernel per call without mesh_fingers (limits, FK of the sphere centres, the self
        and env tests, early exits; ``_kernels.free_rows``): what the planners' validity callbacks
        need, a single state costing a few µs instead of the ~30 µs of the limits test plus
        :meth:`in_collision`. No input validation (q float64 (B, 7) or (7,)); NaN rows read False.

        Args:
            low, high: joint bounds (7,) [rad], inclusive.
        """
        qb = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 7)
        if self.mesh_fingers:
            ok = ((qb >= low) & (qb <= high)).all(axis=1)
            if ok.any():
                ok[ok] = ~self.in_collision(qb[ok])
            return ok
        return K.free_rows(qb, low, high, *self._fused_args())

    def first_invalid(self, q: np.ndarray, low: np.ndarray, high: np.ndarray, in_order: bool = True) -> int:
        """Index of a row of q (B, 7) [rad] that :meth:`free` refuses, or -1 when all are free.

        For an edge's configurations: checking stops at the first refused one. `in_order`: that
        is the first refused row; otherwise rows are visited coarse to fine (the middle of a
        straight edge first, ``_kernels.first_invalid``) and the one found is returned, which need
        not be the first (the -1 answer is the same).
        """
        qb = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 7)
        if self.mesh_fingers:
            ok = self.free(qb, low, high)
            return -1 if ok.all() else int(np.argmin(ok))
        return int(K.first_invalid(qb, not in_order, low, high, *self._fused_args()))

    def min_distance(self, q: np.ndarray) -> np.ndarray:
        """Smallest sdf(centre) − radius over all spheres [m], (B,); negative = penetration; +inf if no obstacles."""
        qb, single = as_batch(q)
        c = self._centres(qb)
        out = K.min_distance(c, self.model.radii, *self._groups, *self._prims[:4], self._prims[4])
        return out[0] if single else out

    def sphere_distances(self, q: np.ndarray, cap: float | None = None) -> np.ndarray:
        """Per-sphere sdf(centre) − radius [m], (B, S); with `cap`, min(that, cap) (faster: far link
        groups and primitives are culled; what the motion certificate needs)."""
        qb, _ = as_batch(q)
        if cap is not None:
            return self._capped_distances(qb, float(cap))
        d, _ = K.sphere_distance(self._centres(qb), self.model.radii, *self._prims, False)
        return d

    def _capped_distances(self, qb: np.ndarray, cap: float) -> np.ndarray:
        """sphere_distances(qb, cap) (B, S), each configuration's row computed once per checker (the
        kernel's rows are independent of each other; at most 20,000 rows are kept)."""
        out = np.empty((qb.shape[0], len(self.model.radii)))
        todo = self._capped_rows.fill(qb, out, cap)
        if todo:
            idx = [i for i, _ in todo]
            fresh = K.sphere_distance_capped(self._centres(np.ascontiguousarray(qb[idx])), self.model.radii,
                                             *self._groups, *self._prims, cap)
            out[idx] = fresh
            for (_, key), row in zip(todo, fresh):
                self._capped_rows.put(key, row)
        return out

    def sphere_distance_gradients(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-sphere distances (B, S) [m] and their gradients w.r.t. the sphere centre (B, S, 3).

        The gradient is the unit normal of the closest obstacle at the centre, in the base frame
        (pointing away from the obstacle). Chain it with robot.kinematics.point_jacobian for d/dq.
        """
        qb, _ = as_batch(q)
        return K.sphere_distance(self._centres(qb), self.model.radii, *self._prims, True)

    # ---- floating gripper ---------------------------------------------------------------------
    def gripper_sphere_centers(self, poses: np.ndarray) -> np.ndarray:
        """Hand + finger sphere centres (B, G, 3) for T_right_gripper_in_base poses (B, 4, 4)."""
        t = np.asarray(poses, dtype=np.float64)
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3 or t.shape[1:] != (4, 4):
            raise ValueError(f"gripper poses must have shape (4, 4) or (B, 4, 4), got {np.shape(poses)}")
        if not np.all(np.isfinite(t)):
            raise ValueError("gripper poses contain NaN or inf")
        return np.ascontiguousarray(np.einsum("bij,sj->bsi", t[:, :3, :3], self._grip_local) + t[:, None, :3, 3])

    @property
    def gripper_radii(self) -> np.ndarray:
        """Radii (G,) of the gripper spheres, in the order of gripper_sphere_centers."""
        return self.model.radii[self._grip]

    def gripper_collision(self, poses: np.ndarray) -> np.ndarray:
        """True where a floating gripper (fingers at this checker's finger_width) at T_right_gripper_in_base
        (B, 4, 4) penetrates an obstacle, bool (B,)."""
        single = np.ndim(poses) == 2
        c = self.gripper_sphere_centers(poses)
        starts, bounds = self._grip_groups
        out = K.env_any(c, np.ascontiguousarray(self.gripper_radii), starts, bounds, *self._prims)
        return out[0] if single else out
