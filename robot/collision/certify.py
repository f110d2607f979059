"""Certified collision-free motion between checked configurations (conservative advancement).

A straight joint-space segment ``q(s) = q_a + s (q_b − q_a)``, s ∈ [0, 1], moves every point p of the
robot along a path no longer than

    M_p = Σ_j |Δq_j| · R_j(p),      R_j(p) ≥ max over configurations of dist(p, axis of joint j),

because ``dp/ds = Σ_j (z_j × (p − o_j)) Δq_j`` and ``|z_j × (p − o_j)|`` is p's distance to the axis of
joint j (only the joints upstream of p's link count). The reach R_j is computed once from the URDF
of pybullet_data (joint origins) and the collision meshes' vertices or the sphere model's centres,
never hand-typed (:func:`reach_table`; derivation in docs/verification.md). Any distance to the
scene is 1-Lipschitz in the position of the moving points, so with a part's clearance d_a at q_a and
d_b at q_b the clearance over the whole segment is at least

    L = (d_a + d_b − M) / 2        (the two cones d_a − M s and d_b − M (1 − s) meet at that height),

with M the largest M_p over the part. A segment is *certified* with clearance ``required`` when
L ≥ required for every part; otherwise it is halved and both halves are tried again (one batched
distance call per level). A checked configuration with d < required ends the search: the motion is
not certifiable. This proves the continuous motion, not a sample of it: a 4 mm wall cannot be
crossed unseen, whatever the joint step.

Parts and distances (both are lower bounds of the true mesh distance, so either certifies the mesh):

- **spheres** (:func:`sphere_distance_fn`): per sphere, sdf(centre) − radius. The fitted spheres
  contain each link's collision hull (robot.collision.spheres), so this lower-bounds the mesh
  distance; the reach of a sphere is that of its centre. Cheap (numba); used first, and alone by
  the planners and the smoothing.
- **links** (:func:`mesh_distance_fn`): per link, pybullet's closest distance between the link's
  convex collision hull and the obstacles (margin corrected, robot.collision.pybullet_checker).
  The hull contains the mesh FCL tests, so hull clearance ≥ required implies both mesh checkers
  are free by at least that much. Used only for what the spheres could not certify.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from robot.kinematics import LINK_NAMES, fk

__all__ = [
    "ReachTable", "Certificate", "reach_table", "motion_bound", "segment_lower_bound", "certify_segments",
    "certify_polyline", "sphere_distance_fn", "mesh_distance_fn", "SphereCertifier", "gripper_reach",
    "relative_reach", "self_sphere_distance_fn", "self_mesh_distance_fn",
]

#: (B, 7) configurations [rad] -> (B, K) lower bounds of each part's clearance [m].
DistanceFn = Callable[[np.ndarray], np.ndarray]

#: The seven revolute joints drive LINK_NAMES[1..7]; later frames are rigid on panda_link7.
_ARM_LINKS = 7


@dataclass(frozen=True, eq=False)
class ReachTable:
    """Per part, per joint: an upper bound [m] of the distance from the joint's axis to the part.

    Attributes:
        link: (L, 7) for every frame of LINK_NAMES (0 for joints downstream of the link; links
            without geometry are 0), bounding every collision-mesh vertex of the link.
        sphere: (S, 7) for the spheres of the committed sphere model, bounding their centres.
    """

    link: np.ndarray
    sphere: np.ndarray


def _driver(link: int) -> int:
    """Index of the revolute link that carries `link` (0 for the fixed base)."""
    return min(link, _ARM_LINKS)


def _joint_offsets() -> np.ndarray:
    """(8, 3): translation of joint k's origin in its parent's frame for k = 1..7 (row 0 unused)."""
    from robot.urdf import joints

    by_child = {j.child: j for j in joints()}
    out = np.zeros((_ARM_LINKS + 1, 3))
    for k in range(1, _ARM_LINKS + 1):
        out[k] = by_child[LINK_NAMES[k]].origin[:3, 3]
    return out


def point_reach(points: np.ndarray, link: int) -> np.ndarray:
    """Reach bounds (7,) [m] for points (P, 3) given in the frame of LINK_NAMES[link] (max over points).

    The points are first expressed in the frame of the revolute link that carries them (the hand and
    fingers are rigid on panda_link7, fingers at FINGER_WIDTH). For joint j of that link r:
    j = r: the exact distance hypot(v_x, v_y) to its own z axis; j < r: dist(o_{j+1}, axis j) +
    Σ_{k=j+2..r} |t_k| + |v| (triangle inequality along the chain; joint k's rotation keeps
    |p − o_k| fixed).
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.zeros(_ARM_LINKS)
    r = _driver(link)
    if r == 0 or points.shape[0] == 0:
        return out
    frames = fk(np.zeros(_ARM_LINKS))
    t = np.linalg.inv(frames[r]) @ frames[link]
    v = points @ t[:3, :3].T + t[:3, 3]  # in the frame of link r
    norm_v = np.linalg.norm(v, axis=1).max()
    offsets = _joint_offsets()
    lengths = np.linalg.norm(offsets, axis=1)
    out[r - 1] = np.hypot(v[:, 0], v[:, 1]).max()
    for j in range(1, r):
        out[j - 1] = np.hypot(offsets[j + 1, 0], offsets[j + 1, 1]) + lengths[j + 2:r + 1].sum() + norm_v
    return out


@lru_cache(maxsize=1)
def reach_table() -> ReachTable:
    """The reach of every link mesh and every sphere (computed once from the URDF and the data)."""
    from robot.collision.fcl_checker import link_meshes
    from robot.collision.spheres import SphereModel

    link = np.zeros((len(LINK_NAMES), _ARM_LINKS))
    for name, vertices, _ in link_meshes():
        i = LINK_NAMES.index(name)
        link[i] = np.maximum(link[i], point_reach(vertices, i))
    model = SphereModel.load()
    sphere = np.stack([point_reach(c[None], int(l)) for c, l in zip(model.centers_local, model.link)])
    for arr in (link, sphere):
        arr.flags.writeable = False
    return ReachTable(link, sphere)


def gripper_reach(points_in_gripper: np.ndarray) -> float:
    """Largest distance [m] of points (P, 3) given in the `right_gripper` frame from its origin.

    For a floating-gripper segment (linear translation Δt, slerp through angle θ) every such point
    moves at most |Δt| + θ · gripper_reach (the SE(3) analogue of :func:`motion_bound`).
    """
    return float(np.linalg.norm(np.atleast_2d(points_in_gripper), axis=1).max())


def motion_bound(qa: np.ndarray, qb: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """M (B, K) [m]: how far any point of each part can move along the segments qa → qb (B, 7)."""
    return np.abs(np.asarray(qb) - np.asarray(qa)) @ reach.T


def segment_lower_bound(da: np.ndarray, db: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """Certified clearance over a segment: min(d_a, d_b, (d_a + d_b − M) / 2), elementwise [m]."""
    return np.minimum(np.minimum(da, db), 0.5 * (da + db - bound))


@dataclass(frozen=True)
class Certificate:
    """Result of :func:`certify_segments` / :func:`certify_polyline`.

    Attributes:
        certified: every segment has certified clearance ≥ required.
        min_checked_m: the smallest part clearance at any configuration checked [m].
        lower_bound_m: the smallest certified segment clearance [m] (−inf when not certified).
        num_checked: configurations whose distances were computed (endpoints included).
        open_a, open_b: (U, 7) segments left uncertified (empty when certified, or when a checked
            configuration fell below `required`, which ends the search: ``violated``).
        violated: some checked configuration has clearance < required.
        open_parts: (U, K) bool, per open segment the parts whose certified clearance over it is
            below `required` (the others are proven clear along it: a finer stage need not ask
            about them there).
    """

    certified: bool
    min_checked_m: float
    lower_bound_m: float
    num_checked: int
    open_a: np.ndarray
    open_b: np.ndarray
    violated: bool
    open_parts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))


def certify_segments(
    qa: np.ndarray,
    qb: np.ndarray,
    distance_fn: DistanceFn,
    reach: np.ndarray,
    required: float,
    *,
    da: np.ndarray | None = None,
    db: np.ndarray | None = None,
    max_depth: int = 16,
    stop_on_violation: bool = True,
    weight: np.ndarray | None = None,
) -> Certificate:
    """Certify segments qa[i] → qb[i] (B, 7) by conservative advancement with bisection.

    Args:
        qa, qb: segment ends (B, 7) [rad].
        distance_fn: per-part clearance lower bounds, (B, 7) -> (B, K) [m].
        reach: (K, 7) reach of the parts (:class:`ReachTable` rows).
        required: clearance to certify [m] (0: collision-free), one value or one per part (K,).
        da, db: distances at qa / qb when already known ((B, K)).
        max_depth: halvings per segment before giving up (then the segment stays open).
        stop_on_violation: a checked configuration below `required` ends the search (violated);
            with False, the segments touching it are left open instead (for a finer stage to decide).
        weight: (B,) factors in [0, 1] of `required` per segment (a margin that tapers near the ends
            of a plan); the halves of a segment inherit its factor.

    Returns:
        :class:`Certificate`.
    """
    qa = np.atleast_2d(np.asarray(qa, dtype=np.float64))
    qb = np.atleast_2d(np.asarray(qb, dtype=np.float64))
    checked = 0
    if da is None:
        da = distance_fn(qa)
        checked += qa.shape[0]
    if db is None:
        db = distance_fn(qb)
        checked += qb.shape[0]
    w = np.ones(qa.shape[0]) if weight is None else np.asarray(weight, dtype=np.float64).reshape(-1)
    base = np.broadcast_to(np.asarray(required, dtype=np.float64), (reach.shape[0],))
    req = w[:, None] * base  # (B, K)
    low = float(min(da.min(initial=np.inf), db.min(initial=np.inf)))
    below = bool(np.any(da < req) or np.any(db < req))
    if stop_on_violation and below:
        return Certificate(False, low, -np.inf, checked, _EMPTY, _EMPTY, True)
    return _bisect(qa, qb, da, db, req, distance_fn, reach, max_depth, stop_on_violation, low, below, checked)


_EMPTY = np.zeros((0, 7))
_EMPTY.flags.writeable = False


def _bisect(qa, qb, da, db, req, distance_fn, reach, max_depth: int, stop_on_violation: bool, low: float,
            below: bool, checked: int) -> Certificate:
    """The bisection loop of :func:`certify_segments` (segments (B, 7), end distances (B, K),
    requirements (B, K)); one batched distance call per level for every open segment."""
    best_lb = np.inf
    held_a, held_b, held_parts = [], [], []  # segments left open because an end is below `required`
    parts = np.zeros((0, reach.shape[0]), dtype=bool)
    for depth in range(max_depth + 1):
        if not stop_on_violation:
            bad = np.any((da < req) | (db < req), axis=1)
            if bad.any():
                held_a.append(qa[bad])
                held_b.append(qb[bad])
                held_parts.append(segment_lower_bound(da[bad], db[bad], motion_bound(qa[bad], qb[bad], reach))
                                  < req[bad])
                qa, qb, da, db, req = qa[~bad], qb[~bad], da[~bad], db[~bad], req[~bad]
        lb = segment_lower_bound(da, db, motion_bound(qa, qb, reach))
        ok = np.all(lb >= req, axis=1)
        if ok.any():
            best_lb = min(best_lb, float(lb[ok].min()))
        parts = (lb < req)[~ok]
        qa, qb, da, db, req = qa[~ok], qb[~ok], da[~ok], db[~ok], req[~ok]
        if qa.shape[0] == 0 or depth == max_depth:
            break
        mid = 0.5 * (qa + qb)
        dm = distance_fn(mid)
        checked += mid.shape[0]
        low = min(low, float(dm.min()))
        below = below or bool(np.any(dm < req))
        if stop_on_violation and below:
            return Certificate(False, low, -np.inf, checked, _EMPTY, _EMPTY, True)
        qa, qb = np.concatenate([qa, mid]), np.concatenate([mid, qb])
        da, db = np.concatenate([da, dm]), np.concatenate([dm, db])
        req = np.concatenate([req, req])
    open_a = np.concatenate(held_a + [qa]) if held_a else qa
    open_b = np.concatenate(held_b + [qb]) if held_b else qb
    if open_a.shape[0] == 0:
        return Certificate(True, low, best_lb, checked, _EMPTY, _EMPTY, False)
    open_parts = np.concatenate(held_parts + [parts]) if held_parts else parts
    return Certificate(False, low, -np.inf, checked, open_a, open_b, below, open_parts)


def certify_polyline(path: np.ndarray, distance_fn: DistanceFn, reach: np.ndarray, required: float,
                     *, max_depth: int = 16, stop_on_violation: bool = True,
                     weight: np.ndarray | None = None) -> Certificate:
    """:func:`certify_segments` over the segments of a polyline (N, 7) (one distance call for the vertices)."""
    path = np.atleast_2d(np.asarray(path, dtype=np.float64))
    d = distance_fn(path)
    if path.shape[0] == 1:
        low = float(d.min(initial=np.inf))
        ok = bool(np.all(d >= np.asarray(required)))
        return Certificate(ok, low, low if ok else -np.inf, 1, np.zeros((0, 7)), np.zeros((0, 7)), not ok)
    cert = certify_segments(path[:-1], path[1:], distance_fn, reach, required, da=d[:-1], db=d[1:],
                            max_depth=max_depth, stop_on_violation=stop_on_violation, weight=weight)
    return Certificate(cert.certified, cert.min_checked_m, cert.lower_bound_m, cert.num_checked + path.shape[0],
                       cert.open_a, cert.open_b, cert.violated, cert.open_parts)


def sphere_distance_fn(checker, cap: float = 0.1) -> DistanceFn:
    """Per-sphere clearance (B, S) [m] of a :class:`robot.collision.spheres.SphereChecker`, capped
    at `cap` (a lower bound where larger; far spheres are culled)."""
    def fn(q: np.ndarray) -> np.ndarray:
        if q.shape[0] == 0:
            return np.zeros((0, len(checker.radii)))
        return np.asarray(checker.sphere_distances(q, cap=cap), dtype=np.float64)

    return fn


def relative_reach(links: np.ndarray, reach_a: np.ndarray, reach_b: np.ndarray) -> np.ndarray:
    """Reach rows (P, 7) [m] that bound how fast the distance between two parts of the robot shrinks.

    Part a rides on LINK_NAMES[links[i, 0]], part b on LINK_NAMES[links[i, 1]]; reach_a, reach_b
    (P, 7) are their own reach rows. With r_a ≤ r_b the revolute links carrying them, joints
    j ≤ r_a turn both parts rigidly (their distance does not change); in the frame of link r_a only
    joints r_a < j ≤ r_b move part b, each point by at most |Δq_j| · R_j. So a pair's distance
    shrinks along a segment by at most ``motion_bound`` with the returned row: the downstream
    part's reach with the shared joints' columns zeroed (all zero for two parts rigid on one link).
    """
    links = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    ra, rb = np.minimum(links[:, 0], _ARM_LINKS), np.minimum(links[:, 1], _ARM_LINKS)
    down = np.where((rb >= ra)[:, None], reach_b, reach_a)
    shared = np.minimum(ra, rb)  # joints 1..shared (columns 0..shared-1) move both rigidly
    return np.where(np.arange(_ARM_LINKS)[None, :] < shared[:, None], 0.0, down)


def self_sphere_distance_fn(checker) -> tuple[DistanceFn, np.ndarray]:
    """Per tested link pair, the smallest sphere-sphere gap |c_a − c_b| − r_a − r_b [m], (B, G), and
    the pair reach rows (G, 7) (:func:`relative_reach`, the per-link maximum over its spheres).

    `checker` is a SphereChecker whose self pairs are those to certify (experts.verify's self screen
    tests the mesh checkers' pairs). The spheres contain the link hulls, so a gap ≥ 0 proves the
    two hulls apart; negative gaps decide nothing (the mesh stage does).
    """
    links, start, pa, pb = checker.self_pair_groups
    rsum = checker.radii[pa] + checker.radii[pb]
    sph = reach_table().sphere
    link_of = checker.model.link
    per_link = np.zeros((len(LINK_NAMES), _ARM_LINKS))
    np.maximum.at(per_link, link_of, sph)
    reach = relative_reach(links, per_link[links[:, 0]], per_link[links[:, 1]])

    def fn(q: np.ndarray) -> np.ndarray:
        if q.shape[0] == 0 or len(pa) == 0:
            return np.zeros((q.shape[0], links.shape[0]))
        c = checker.sphere_centers(q)
        gap = np.linalg.norm(c[:, pa] - c[:, pb], axis=2) - rsum
        return np.minimum.reduceat(gap, start[:-1], axis=1)

    return fn, reach


def self_mesh_distance_fn(pybullet_checker, max_distance: float = 0.2,
                          columns: np.ndarray | None = None) -> tuple[DistanceFn, np.ndarray]:
    """Per self-tested link pair, pybullet's hull-hull distance (B, P) [m] (capped at `max_distance`)
    and the pair reach rows (P, 7) (:func:`relative_reach` of the link meshes' reach). `columns`:
    only those pairs (indices into ``self_pair_rows``), in that order (default all)."""
    links = pybullet_checker.self_pair_rows
    if columns is not None:
        columns = np.asarray(columns, dtype=np.int64).reshape(-1)
        links = links[columns]
    table = reach_table().link
    reach = relative_reach(links, table[links[:, 0]], table[links[:, 1]])

    def fn(q: np.ndarray) -> np.ndarray:
        return pybullet_checker.self_pair_distances(q, max_distance, columns=columns)

    return fn, reach


def mesh_distance_fn(pybullet_checker, max_distance: float = 0.2) -> tuple[DistanceFn, np.ndarray]:
    """Per-link hull clearance (B, L) [m] from pybullet and the matching reach rows (L, 7).

    Distances are capped at `max_distance` (a lower bound where the true one is larger).
    """
    links = pybullet_checker.collision_link_rows
    reach = reach_table().link[links]

    def fn(q: np.ndarray) -> np.ndarray:
        return pybullet_checker.link_distances(q, max_distance)

    return fn, reach


class SphereCertifier:
    """The sphere form of the certificate, for planners and smoothing: a polyline is free when every
    segment is certified with sphere clearance ≥ the required margin (every checked configuration too).

    The spheres contain the link hulls, so sphere clearance ≥ m implies mesh clearance ≥ m: the
    sphere model inflated by the margin. As in verification (experts.verify.certified_env), each
    sphere's requirement is capped at half its clearance at the plan's ends (`ends`: the start and
    goal configurations, which may sit closer than the margin to an obstacle); a sphere that
    penetrates at an end by p may penetrate by up to 2p (the spheres are fatter than the meshes,
    which verification checks).

    Args:
        checker: a :class:`robot.collision.spheres.SphereChecker` for the scene.
        margin_m: clearance [m] the spheres must keep.
        ends: (E, 7) configurations [rad] whose sphere clearance caps the requirement (None: no cap).
        max_depth: halvings per segment of the polyline it is given (planners and smoothing hand it
            3° pieces; a piece not certified after 4 halvings, 0.19°, is rejected).
    """

    def __init__(self, checker, margin_m: float = 0.0, *, ends=None, max_depth: int = 4):
        if margin_m < 0:
            raise ValueError(f"margin_m must be >= 0, got {margin_m!r}")
        self.checker = checker
        self.margin_m = float(margin_m)
        self.max_depth = int(max_depth)
        self._fn = sphere_distance_fn(checker)
        self._reach = reach_table().sphere
        if self._reach.shape[0] != len(checker.radii):
            raise ValueError(f"the checker has {len(checker.radii)} spheres, the reach table {self._reach.shape[0]}")
        self.required = np.full(self._reach.shape[0], self.margin_m)
        if ends is not None:
            ends = np.asarray(ends, dtype=np.float64).reshape(-1, 7)
            if ends.shape[0]:
                # a sphere already penetrating at an end (the fat base sphere on its mount, a finger
                # sphere deep in a pocket) may not go deeper than twice that; the meshes decide
                d = self._fn(ends).min(axis=0)
                self.required = np.where(d >= 0, np.minimum(self.required, 0.5 * d), 2.0 * d)

    def with_ends(self, ends) -> "SphereCertifier":
        """The same certifier with its requirement capped by other end configurations (E, 7)."""
        return SphereCertifier(self.checker, self.margin_m, ends=ends, max_depth=self.max_depth)

    def polyline_free(self, path: np.ndarray) -> bool:
        """True when the polyline (N, 7) [rad] keeps sphere clearance ≥ the requirement everywhere."""
        path = np.atleast_2d(np.asarray(path, dtype=np.float64))
        if path.shape[0] < 2:
            return bool(np.all(self._fn(path) >= self.required))
        return certify_polyline(path, self._fn, self._reach, self.required, max_depth=self.max_depth).certified

    __call__ = polyline_free
