"""Geometric fabrics controller for the Panda, written here in numpy + numba.

One rollout follows a list of hand waypoints from a start configuration and integrates the fabric
explicitly (q += dt q̇; q̇ += dt q̈) at `FabricConfig.dt`. Leaves (see :mod:`experts.hybrid.leaves` and
docs/derivations.md):

* end-effector attractor on three hand points of the `right_gripper` frame (its origin and two points
  `hand_point_offset` along its x and y axes), each to the matching point of the current waypoint
  pose: position and orientation with one kind of leaf;
* a barrier for every robot collision sphere against every obstacle, x = signed distance − radius −
  margin, active only while approaching (ẋ < 0), ẍ = k ẋ²/x^p, metric λ w(x)/x;
* joint-limit barriers (the same form on q − lower and upper − q);
* damping (stronger near the goal), end-effector speed control and proximity damping, and a hard
  joint-speed limit.

The leaves are pulled back, M = Σ Jᵢᵀ Mᵢ Jᵢ + base_inertia·I and f = Σ Jᵢᵀ (fᵢ + Mᵢ J̇ᵢ q̇), where
J̇ᵢ q̇ is the backward finite difference (Jᵢ(q_t) − Jᵢ(q_{t−1})) q̇_t / dt of the stored previous leaf
Jacobians (clipped). The geometry q̈_g = −M⁻¹ f is energised with the kinetic energy of the same
metric, ½ q̇ᵀ M q̇ (``energy_metric = "pulled_back"``: q̈ = q̈_g + α q̇ with
α = −(q̇ᵀ M q̈_g + ½ q̇ᵀ Ṁ q̇) / (q̇ᵀ M q̇), Ṁ by a backward difference), so the geometry bends paths
without changing that energy; the forcing by the attractor potentials goes through M⁻¹ and the
damping −β q̇ removes β q̇ᵀ M q̇ ≥ 0 a second: H = ½ q̇ᵀ M q̇ + ψ never grows while the target is
fixed (docs/derivations.md §6). "euclidean" energises with ½‖q̇‖² instead (the form before issue
14, which does not match the M⁻¹ forcing). The posture leaf (toward the start or nominal posture,
constant weight) acts in the null space of the hand Jacobian.

The whole rollout runs inside one compiled function (:func:`_rollout`), vectorised in the sense that
every sphere × obstacle pair is a compiled inner loop: no Python runs per step.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from numba import njit

from experts.hybrid.chain import chain_arrays, fk_into, joints_moving, point_jacobian_into
from experts.hybrid.config import FabricConfig
from experts.hybrid.leaves import attractor_leaf, barrier_leaf, box_distance, cylinder_distance, transform_point
from experts.hybrid.obstacles import PackedObstacles, pack_obstacles
from robot.constants import REAL_JOINT_LIMITS, data_path
from robot.kinematics import LINK_NAMES

#: Rollout status codes (FabricResult.status).
CONVERGED = 0
NOT_CONVERGED = 1
COLLISION = 2
DIVERGED = 3
STATUS_NAMES = ("converged", "not_converged", "collision", "diverged")

class FabricGains(NamedTuple):
    """The scalars of a :class:`FabricConfig` the compiled kernel reads, by name (numba NamedTuple).

    Built once per controller by :func:`fabric_gains`; every field is the config field of the same
    name (:data:`GAIN_FIELDS` maps them one to one), except `energy_pulled_back`, which is
    `energy_metric == "pulled_back"`. Units as in :class:`FabricConfig`.
    """

    dt: float
    attractor_gain: float
    attractor_sharpness: float
    orientation_gain: float
    attractor_metric_far: float
    attractor_metric_near: float
    attractor_metric_radius: float
    damping_near: float
    damping_far: float
    damping_radius: float
    speed_target: float
    speed_gain: float
    barrier_gain: float
    barrier_power: float
    barrier_metric: float
    barrier_cutoff: float
    barrier_margin: float
    proximity_damping: float
    proximity_radius: float
    limit_gain: float
    limit_metric: float
    limit_cutoff: float
    limit_margin: float
    base_inertia: float
    speed_limit: float
    curvature_clip: float
    lookahead: float
    waypoint_timeout_s: float
    settle_timeout_s: float
    settle_position_tol: float
    settle_rotation_tol: float
    settle_speed_tol: float
    collision_abort: float
    initial_speed: float
    posture_gain: float
    posture_metric: float
    posture_sharpness: float
    posture_nullspace: bool
    settle_stall_s: float
    self_barrier_gain: float
    self_barrier_metric: float
    self_barrier_cutoff: float
    self_barrier_margin: float
    posture_damping: float
    energy_pulled_back: bool


#: FabricConfig field -> FabricGains field (one to one; tests/experts/test_fabric.py checks both ways).
GAIN_FIELDS = {name: name for name in FabricGains._fields if name != "energy_pulled_back"}
GAIN_FIELDS["energy_metric"] = "energy_pulled_back"
#: FabricConfig fields read only on the Python side of a rollout (hand points, step budget).
PYTHON_ONLY_FIELDS = ("hand_point_offset", "max_duration_s")


def fabric_gains(config: FabricConfig) -> FabricGains:
    """The kernel's :class:`FabricGains` of a config (float fields as float, the two switches as bool)."""
    values = {}
    for cfg_name, gain_name in GAIN_FIELDS.items():
        value = getattr(config, cfg_name)
        if gain_name == "energy_pulled_back":
            values[gain_name] = value == "pulled_back"
        elif gain_name == "posture_nullspace":
            values[gain_name] = bool(value)
        else:
            values[gain_name] = float(value)
    return FabricGains(**values)


class RobotSpheres(NamedTuple):
    """Collision spheres of the moving links.

    Attributes:
        frame: (S,) int64 index into LINK_NAMES of the frame each sphere moves with.
        joints: (S,) int64 number of joints that move it.
        center: (S, 3) centre in its frame [m].
        radius: (S,) [m].
    """

    frame: np.ndarray
    joints: np.ndarray
    center: np.ndarray
    radius: np.ndarray


@lru_cache(maxsize=4)
def load_robot_spheres(name: str = "panda_spheres.json") -> RobotSpheres:
    """The committed sphere model (robot/data), without the spheres of the fixed base link."""
    with open(data_path(name)) as fh:
        spheres = json.load(fh)["spheres"]
    frame = np.array([LINK_NAMES.index(s["link"]) for s in spheres], dtype=np.int64)
    joints = np.array([joints_moving(int(f)) for f in frame], dtype=np.int64)
    keep = joints > 0
    center = np.array([s["center"] for s in spheres], dtype=np.float64)
    radius = np.array([s["radius"] for s in spheres], dtype=np.float64)
    out = RobotSpheres(frame[keep].copy(), joints[keep].copy(), center[keep].copy(), radius[keep].copy())
    for a in out:
        a.flags.writeable = False
    return out


@dataclass(frozen=True)
class FabricResult:
    """One rollout.

    Attributes:
        path: (T + 1, 7) joint positions [rad] every dt from the start configuration.
        status: CONVERGED, NOT_CONVERGED, COLLISION or DIVERGED (see STATUS_NAMES).
        steps: number of integration steps T.
        min_clearance: smallest sphere-obstacle distance seen (signed distance − radius) [m] among
            the pairs within reach of the barrier cut-off (1e9 when none came that close).
        max_speed: largest |q̇_j| seen [rad/s].
        position_error: final distance of the hand to the last waypoint [m].
        rotation_error: final rotation angle to the last waypoint [rad].
    """

    path: np.ndarray
    status: int
    steps: int
    min_clearance: float
    max_speed: float
    position_error: float
    rotation_error: float

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status]


#: link pairs with sphere-sphere barrier leaves (self collision): the gripper against the forearm and
#: the upper arm, which the mesh checkers test and which a wrist folding back can bring together.
SELF_BARRIER_LINKS = (
    (("panda_hand", "panda_leftfinger", "panda_rightfinger"),
     ("panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5")),
)


def self_barrier_pairs(spheres: RobotSpheres) -> tuple[np.ndarray, np.ndarray]:
    """Sphere index pairs (a, b), int64 (P,) each, of :data:`SELF_BARRIER_LINKS`."""
    names = [LINK_NAMES[f] for f in spheres.frame]
    pa, pb = [], []
    for group_a, group_b in SELF_BARRIER_LINKS:
        for i, ni in enumerate(names):
            if ni not in group_a:
                continue
            for j, nj in enumerate(names):
                if nj in group_b:
                    pa.append(i)
                    pb.append(j)
    return np.array(pa, dtype=np.int64), np.array(pb, dtype=np.int64)


class FabricController:
    """The fabric of one scene: robot spheres, packed obstacles and the gains of a FabricConfig.

    Args:
        obstacles: the scene's obstacles (anything with the contract's arrays, e.g.
            :class:`robot.primitives.Obstacles`).
        config: gains and tolerances.
        spheres: robot collision spheres (default: the committed model).
    """

    def __init__(self, obstacles, config: FabricConfig | None = None, spheres: RobotSpheres | None = None):
        self.config = config if config is not None else FabricConfig()
        self.spheres = spheres if spheres is not None else load_robot_spheres()
        self.obstacles: PackedObstacles = pack_obstacles(obstacles)
        self.self_pairs = self_barrier_pairs(self.spheres) if self.config.self_barrier_gain > 0 else (
            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        c = self.config
        self.gains: FabricGains = fabric_gains(c)
        off = c.hand_point_offset
        #: hand points in the right_gripper frame: origin, +x, +y.
        self.hand_offsets = np.array([[0.0, 0.0, 0.0], [off, 0.0, 0.0], [0.0, off, 0.0]])

    def hand_points(self, poses: np.ndarray) -> np.ndarray:
        """The three attractor points of poses (N, 4, 4) `T_gripper_in_base` -> (N, 3, 3) [m]."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        return np.einsum("nij,kj->nki", poses[:, :3, :3], self.hand_offsets) + poses[:, None, :3, 3]

    def rollout(
        self,
        q0: np.ndarray,
        waypoints: np.ndarray,
        posture_config: np.ndarray | None = None,
        qd0: np.ndarray | None = None,
        posture_nullspace: bool | None = None,
    ) -> FabricResult:
        """Follow waypoints (N, 4, 4) `T_gripper_in_base` from q0 (7,) and settle on the last one.

        `posture_config` (7,) switches on the posture leaf: a joint-space attractor toward it with a
        constant weight (`posture_gain`), projected onto the null space of the hand Jacobian when
        `posture_nullspace` (then it only chooses the redundancy, e.g. keeps the start's elbow, and
        never pulls the hand off the waypoints; `posture_nullspace` overrides the config's choice:
        False makes it a plain attractor leaf, a conservative potential whose minimum agrees with
        the hand attractor's when FK(posture_config) is the last waypoint). `qd0` (7,) [rad/s] sets
        the initial joint velocity (default: `initial_speed` along the first acceleration, as the
        reference).

        Per waypoint: step until every hand point is within `lookahead` of it (several waypoints may
        pass in one step) or `waypoint_timeout_s` passed; on the last one, step until the position
        error < `settle_position_tol`, the rotation error < `settle_rotation_tol` and the joint speed
        < `settle_speed_tol`, or `settle_timeout_s` passed, or the error stalled for
        `settle_stall_s`. The whole rollout never exceeds `max_duration_s` of simulated time.
        """
        c = self.config
        # fresh writable copies: a read-only input would make numba compile another specialisation
        q0 = np.array(q0, dtype=np.float64, copy=True).reshape(7)
        waypoints = np.asarray(waypoints, dtype=np.float64).reshape(-1, 4, 4)
        points = np.ascontiguousarray(self.hand_points(waypoints))
        goal_rot = np.array(waypoints[-1, :3, :3], dtype=np.float64, copy=True)
        n_wp = waypoints.shape[0]
        max_steps = int(np.ceil(min(n_wp * c.waypoint_timeout_s + c.settle_timeout_s, c.max_duration_s) / c.dt)) + 1
        out = np.empty((max_steps + 1, 7))
        lo = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 0])
        hi = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 1])
        stats = np.zeros(4)
        has_posture = posture_config is not None and c.posture_gain > 0
        posture = np.array(posture_config if has_posture else q0, dtype=np.float64, copy=True).reshape(7)
        gains = self.gains
        if posture_nullspace is not None:
            gains = gains._replace(posture_nullspace=bool(posture_nullspace))
        has_qd0 = qd0 is not None
        qd_init = np.array(qd0 if has_qd0 else np.zeros(7), dtype=np.float64, copy=True).reshape(7)
        steps, status = _rollout(
            q0, qd_init, has_qd0, points, goal_rot, self.hand_offsets, posture, has_posture,
            self.spheres, self.obstacles, chain_arrays(), lo, hi, self.self_pairs[0], self.self_pairs[1],
            gains, max_steps, out, stats,
        )
        return FabricResult(
            path=out[: steps + 1].copy(),
            status=int(status),
            steps=int(steps),
            min_clearance=float(stats[0]),
            max_speed=float(stats[1]),
            position_error=float(stats[2]),
            rotation_error=float(stats[3]),
        )


# ---- the compiled kernel -----------------------------------------------------------------------
# Every leaf below adds its pulled-back terms to the metric M (7, 7) `mm` and the right-hand side
# `rhs` (7, 2): column 0 the geometry force Σ Jᵢᵀ (fᵢ + Mᵢ J̇ᵢ q̇), column 1 the forcing (potential
# gradients and proximity damping). :func:`_rollout` calls them in a fixed order (attractors,
# posture, obstacles, self, limits): floating-point sums depend on it.


@njit(cache=True, inline="always")
def _accumulate(mm, rhs, jac, r, m, scale, geometry, forcing):  # pragma: no cover - compiled
    """Pull back one scalar leaf with Jacobian row J = jac[r] (jac (R, 7)) and metric m.

    M += m Jᵀ J; rhs₀ += (Jᵀ scale) geometry; rhs₁ += Jᵀ forcing. The geometry term
    fᵢ + mᵢ J̇ᵢ q̇ is passed as `scale · geometry`: (1, fᵢ + mᵢ J̇ᵢ q̇) for the barriers and
    (mᵢ, J̇ᵢ q̇) for the attractors (fᵢ = 0), each in the evaluation order of that leaf.
    """
    for i in range(7):
        ji = jac[r, i]
        rhs[i, 0] += ji * scale * geometry
        rhs[i, 1] += ji * forcing
        for j in range(7):
            mm[i, j] += m * ji * jac[r, j]


@njit(cache=True, inline="always")
def _accumulate_diagonal(mm, rhs, col, j, m, f):  # pragma: no cover - compiled
    """Pull back a leaf on joint j alone (J = ±e_j): M_jj += m, rhs[j, col] += f (f already signed)."""
    mm[j, j] += m
    rhs[j, col] += f


@njit(cache=True)
def _reset(mm, rhs, base):  # pragma: no cover - compiled
    """M = base·I, rhs = 0."""
    for a in range(7):
        for b in range(7):
            mm[a, b] = base if a == b else 0.0
        rhs[a, 0] = 0.0
        rhs[a, 1] = 0.0


@njit(cache=True, inline="always")
def _clipped_rate(jac, r, jac_prev, r_prev, qd, dt, clip):  # pragma: no cover - compiled
    """J̇ q̇ ≈ (jac[r] − jac_prev[r_prev]) q̇ / dt of one Jacobian row (rows (R, 7)), clipped to ±clip."""
    curv = 0.0
    for j in range(7):
        curv += (jac[r, j] - jac_prev[r_prev, j]) * qd[j]
    curv /= dt
    return min(clip, max(-clip, curv))


@njit(cache=True)
def _hand_points(frames, eef, hand_offsets, hp, jh):  # pragma: no cover - compiled
    """The three hand points hp (3, 3) [m] of frame `eef` and their Jacobians jh (9, 7) (row 3k + axis)."""
    for k in range(3):
        transform_point(frames[eef], hand_offsets[k], hp[k])
        point_jacobian_into(frames, 7, hp[k], jh[3 * k : 3 * k + 3])


@njit(cache=True, inline="always")
def _point_distance(p, target):  # pragma: no cover - compiled
    """‖p − target‖ of two 3-vectors [m]."""
    d = 0.0
    for a in range(3):
        e = p[a] - target[a]
        d += e * e
    return np.sqrt(d)


@njit(cache=True)
def _waypoint_progress(hp, points, wp, wp_time, lookahead, timeout):  # pragma: no cover - compiled
    """Waypoint bookkeeping: the index (and its time [s]) after passing every reached waypoint.

    Waypoint wp counts as reached when every hand point hp (3, 3) is within `lookahead` [m] of its
    points[wp] (N, 3, 3), or after `timeout` [s] on it; the last waypoint is never passed.
    """
    n_wp = points.shape[0]
    while wp < n_wp - 1:
        far = 0.0
        for k in range(3):
            far = max(far, _point_distance(hp[k], points[wp, k]))
        if far < lookahead or wp_time >= timeout:
            wp += 1
            wp_time = 0.0
        else:
            break
    return wp, wp_time


@njit(cache=True)
def _goal_errors(hp, frame_eef, goal_point, goal_rot):  # pragma: no cover - compiled
    """(position error [m] of the hand origin to goal_point (3,), rotation angle [rad] to goal_rot (3, 3))."""
    pos_err = _point_distance(hp[0], goal_point)
    tr = 0.0
    for a in range(3):
        for b in range(3):
            tr += frame_eef[a, b] * goal_rot[a, b]
    return pos_err, np.arccos(min(1.0, max(-1.0, (tr - 1.0) / 2.0)))


@njit(cache=True)
def _settle(pos_err, rot_err, speed, settle_time, best_err, stall, g):  # pragma: no cover - compiled
    """Settling on the last waypoint: (status or −1 to go on, best error, stall time [s])."""
    if pos_err < g.settle_position_tol and rot_err < g.settle_rotation_tol and speed < g.settle_speed_tol:
        return CONVERGED, best_err, stall
    if settle_time >= g.settle_timeout_s:
        return NOT_CONVERGED, best_err, stall
    err = pos_err + 0.1 * rot_err
    if err < best_err - 1e-4:
        return -1, err, 0.0
    stall += g.dt
    if stall >= g.settle_stall_s:
        return NOT_CONVERGED, best_err, stall
    return -1, best_err, stall


@njit(cache=True)
def _hand_attractors(mm, rhs, hp, jh, jh_prev, target, qd, step, g):  # pragma: no cover - compiled
    """Attractor leaves of the three hand points hp (3, 3) toward target (3, 3) (docs/derivations.md (3), (4)).

    Point 0 has `attractor_gain`, the two orientation points `orientation_gain`; coordinate a of
    point k is row 3k + a of jh (9, 7); J̇q̇ from jh_prev (9, 7) (updated here; ignored at step 0).
    """
    for k in range(3):
        gain = g.attractor_gain if k == 0 else g.orientation_gain
        r = _point_distance(hp[k], target[k])
        m, s = attractor_leaf(
            r, gain, g.attractor_sharpness, g.attractor_metric_far, g.attractor_metric_near, g.attractor_metric_radius
        )
        for a in range(3):
            curv = 0.0
            if step > 0:
                curv = _clipped_rate(jh, 3 * k + a, jh_prev, 3 * k + a, qd, g.dt, g.curvature_clip)
            _accumulate(mm, rhs, jh, 3 * k + a, m, m, curv, s * (hp[k, a] - target[k, a]))
        for a in range(3):
            for j in range(7):
                jh_prev[3 * k + a, j] = jh[3 * k + a, j]


@njit(cache=True)
def _posture_nullspace(post_acc, q, posture, s, jh, lam):  # pragma: no cover - compiled
    """post_acc (7,) = N g, g = s (q − posture), N g = g − Jᵀ (J Jᵀ + λ² I)⁻¹ J g, J = jh (9, 7)."""
    jj = np.empty((9, 9))
    jg = np.empty(9)
    for u in range(9):
        acc = 0.0
        for j in range(7):
            acc += jh[u, j] * s * (q[j] - posture[j])
        jg[u] = acc
        for v in range(9):
            acc = 0.0
            for j in range(7):
                acc += jh[u, j] * jh[v, j]
            jj[u, v] = acc + (lam * lam if u == v else 0.0)
    y = np.linalg.solve(jj, jg)
    for j in range(7):
        acc = s * (q[j] - posture[j])
        for u in range(9):
            acc -= jh[u, j] * y[u]
        post_acc[j] = acc


@njit(cache=True)
def _posture(mm, rhs, post_acc, q, posture, jh, g):  # pragma: no cover - compiled
    """Posture leaf x = q − posture, constant metric (docs/derivations.md §2, (4a)).

    With `posture_nullspace` the gradient is projected into the hand Jacobian's null space and
    written to post_acc (7,) as an acceleration; otherwise a plain attractor pulled back (J = I).
    """
    r2 = 0.0
    for j in range(7):
        e = q[j] - posture[j]
        r2 += e * e
    r = np.sqrt(r2)
    m, s = attractor_leaf(r, g.posture_gain, g.posture_sharpness, g.posture_metric, g.posture_metric, 1.0)
    if g.posture_nullspace:
        _posture_nullspace(post_acc, q, posture, s, jh, g.posture_damping)
    else:
        for j in range(7):
            _accumulate_diagonal(mm, rhs, 1, j, m, s * (q[j] - posture[j]))


@njit(cache=True, inline="always")
def _proximity_damping(m, x, xd, g):  # pragma: no cover - compiled
    """Forcing of the proximity damping of a barrier leaf (metric m, distance x [m], rate xd)."""
    if x < g.proximity_radius:
        return m * g.proximity_damping * (1.0 - max(x, 0.0) / g.proximity_radius) * xd
    return 0.0


@njit(cache=True, inline="always")
def _obstacle_bound(ps, box_c, box_h, cyl_c, cyl_rad, cyl_hh, oi):  # pragma: no cover - compiled
    """(distance [m] of ps (3,) to obstacle oi's centre, radius of its bounding sphere [m]).

    The arrays are those of :class:`PackedObstacles`; obstacle oi is box oi, or cylinder oi − C.
    """
    n_box = box_c.shape[0]
    if oi < n_box:
        bc0 = ps[0] - box_c[oi, 0]
        bc1 = ps[1] - box_c[oi, 1]
        bc2 = ps[2] - box_c[oi, 2]
        bound = np.sqrt(box_h[oi, 0] ** 2 + box_h[oi, 1] ** 2 + box_h[oi, 2] ** 2)
    else:
        ci = oi - n_box
        bc0 = ps[0] - cyl_c[ci, 0]
        bc1 = ps[1] - cyl_c[ci, 1]
        bc2 = ps[2] - cyl_c[ci, 2]
        bound = np.sqrt(cyl_rad[ci] ** 2 + cyl_hh[ci] ** 2)
    return np.sqrt(bc0 * bc0 + bc1 * bc1 + bc2 * bc2), bound


@njit(cache=True, inline="always")
def _obstacle_leaf(mm, rhs, x, grad, js, qd, jx, jx_prev, pair, had_prev, g):  # pragma: no cover - compiled
    """One sphere-obstacle barrier (docs/derivations.md (5)): x [m], J = gradᵀ js written to jx (1, 7).

    J̇q̇ from row `pair` of jx_prev (S·O, 7) when had_prev (the row is then overwritten with J).
    """
    xd = 0.0
    for j in range(7):
        jx[0, j] = grad[0] * js[0, j] + grad[1] * js[1, j] + grad[2] * js[2, j]
        xd += jx[0, j] * qd[j]
    curv = 0.0
    if had_prev:
        curv = _clipped_rate(jx, 0, jx_prev, pair, qd, g.dt, g.curvature_clip)
    for j in range(7):
        jx_prev[pair, j] = jx[0, j]
    m, fl = barrier_leaf(x, xd, g.barrier_gain, g.barrier_power, g.barrier_metric, g.barrier_cutoff)
    if m == 0.0:
        return
    _accumulate(mm, rhs, jx, 0, m, 1.0, fl + m * curv, _proximity_damping(m, x, xd, g))


@njit(cache=True)
def _obstacle_barriers(mm, rhs, frames, qd, sph, obs, jx_prev, have_prev, min_clear, g):  # pragma: no cover
    """Barriers of every robot sphere against every obstacle: (smallest clearance [m], collided).

    Pairs whose bounding-sphere distance or clearance minus the margin reaches `barrier_cutoff` are
    off (and forget their previous Jacobian, row si·O + oi of jx_prev (S·O, 7) / have_prev (S, O)).
    Collided: a sphere penetrates deeper than `collision_abort`. The NamedTuples are unpacked once
    here: reading a member inside the pair loop costs more than the pair's arithmetic in numba.
    """
    box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh = obs
    frame, joints, center, radius = sph
    n_box = box_c.shape[0]
    n_obs = n_box + cyl_c.shape[0]
    ps = np.empty(3)
    js = np.empty((3, 7))
    grad = np.empty(3)
    jx = np.empty((1, 7))
    collided = False
    for si in range(frame.shape[0]):
        transform_point(frames[frame[si]], center[si], ps)
        jac_done = False
        for oi in range(n_obs):
            dc, bound = _obstacle_bound(ps, box_c, box_h, cyl_c, cyl_rad, cyl_hh, oi)
            lower = dc - bound - radius[si]
            if lower - g.barrier_margin >= g.barrier_cutoff:
                have_prev[si, oi] = False
                continue
            # signed distance and normal, written here: behind a helper function numba runs this 2x slower
            if oi < n_box:
                dist = box_distance(ps, box_c[oi], box_r[oi], box_h[oi], grad)
            else:
                ci = oi - n_box
                dist = cylinder_distance(ps, cyl_c[ci], cyl_r[ci], cyl_rad[ci], cyl_hh[ci], grad)
            clear = dist - radius[si]
            if clear < min_clear:
                min_clear = clear
            if clear < -g.collision_abort:
                collided = True
            x = clear - g.barrier_margin
            if x >= g.barrier_cutoff:
                have_prev[si, oi] = False
                continue
            if not jac_done:
                point_jacobian_into(frames, joints[si], ps, js)
                jac_done = True
            _obstacle_leaf(mm, rhs, x, grad, js, qd, jx, jx_prev, si * n_obs + oi, have_prev[si, oi], g)
            have_prev[si, oi] = True
    return min_clear, collided


@njit(cache=True)
def _self_barriers(mm, rhs, frames, qd, sph, self_a, self_b, cs, js_all, js_step, step, g):  # pragma: no cover
    """Self-collision barriers on sphere pairs (self_a, self_b) (P,) (docs/derivations.md §7).

    x = |c_a − c_b| − r_a − r_b − margin, J = nᵀ (J_a − J_b), J̇ ≈ 0. cs (S, 3) and js_all (S, 3, 7)
    are scratch; js_step (S,) marks the step each sphere's Jacobian was computed at.
    """
    center = sph.center
    radius = sph.radius
    joints = sph.joints
    for si in range(sph.frame.shape[0]):
        transform_point(frames[sph.frame[si]], center[si], cs[si])
    jx = np.empty((1, 7))
    for pi in range(self_a.shape[0]):
        sa = self_a[pi]
        sb = self_b[pi]
        d0 = cs[sa, 0] - cs[sb, 0]
        d1 = cs[sa, 1] - cs[sb, 1]
        d2 = cs[sa, 2] - cs[sb, 2]
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        x = dist - radius[sa] - radius[sb] - g.self_barrier_margin
        if x >= g.self_barrier_cutoff or dist < 1e-9:
            continue
        for s2 in (sa, sb):
            if js_step[s2] != step:
                point_jacobian_into(frames, joints[s2], cs[s2], js_all[s2])
                js_step[s2] = step
        xd = 0.0
        for j in range(7):
            jx[0, j] = (
                d0 * (js_all[sa, 0, j] - js_all[sb, 0, j])
                + d1 * (js_all[sa, 1, j] - js_all[sb, 1, j])
                + d2 * (js_all[sa, 2, j] - js_all[sb, 2, j])
            ) / dist
            xd += jx[0, j] * qd[j]
        m, fl = barrier_leaf(
            x, xd, g.self_barrier_gain, g.barrier_power, g.self_barrier_metric, g.self_barrier_cutoff
        )
        if m == 0.0:
            continue
        _accumulate(mm, rhs, jx, 0, m, 1.0, fl, _proximity_damping(m, x, xd, g))


@njit(cache=True)
def _limit_barriers(mm, rhs, q, qd, lo, hi, g):  # pragma: no cover - compiled
    """Joint-limit barriers on q − lo − margin (J = e_j) and hi − margin − q (J = −e_j) [rad]."""
    k, p, lam, cut = g.limit_gain, g.barrier_power, g.limit_metric, g.limit_cutoff
    for j in range(7):
        m, fl = barrier_leaf(q[j] - lo[j] - g.limit_margin, qd[j], k, p, lam, cut)
        _accumulate_diagonal(mm, rhs, 0, j, m, fl)
        m, fl = barrier_leaf(hi[j] - g.limit_margin - q[j], -qd[j], k, p, lam, cut)
        _accumulate_diagonal(mm, rhs, 0, j, m, -fl)


@njit(cache=True)
def _energy_rate(mm, mm_prev, sol, qd, step, g):  # pragma: no cover - compiled
    """α of the energisation q̈ = q̈_g + α q̇ with q̈_g = −sol[:, 0] (docs/derivations.md (6)).

    pulled_back: α = (q̇ᵀ M sol₀ − ½ q̇ᵀ Ṁ q̇) / (q̇ᵀ M q̇), Ṁ ≈ (M − mm_prev) / dt (mm_prev updated),
    |α| dt ≤ 0.5; euclidean: α = q̇ᵀ sol₀ / ‖q̇‖².
    """
    dt = g.dt
    vv = 0.0
    vg = 0.0
    if not g.energy_pulled_back:
        for j in range(7):
            vv += qd[j] * qd[j]
            vg += qd[j] * sol[j, 0]
        return vg / vv if vv > 1e-12 else 0.0
    vdm = 0.0
    for a in range(7):
        mq = 0.0
        dq = 0.0
        for b in range(7):
            mq += mm[a, b] * qd[b]
            dq += (mm[a, b] - mm_prev[a, b]) * qd[b]
        vv += qd[a] * mq
        vg += mq * sol[a, 0]
        if step > 0:
            vdm += qd[a] * dq
    proj = (vg - 0.5 * vdm / dt) / vv if vv > 1e-12 else 0.0
    proj = min(0.5 / dt, max(-0.5 / dt, proj))
    for a in range(7):
        for b in range(7):
            mm_prev[a, b] = mm[a, b]
    return proj


@njit(cache=True)
def _damping(jh, qd, pos_err, g):  # pragma: no cover - compiled
    """Damping β [1/s]: `damping_near` within `damping_radius` of the goal, plus the hand's speed control."""
    beta = g.damping_near if pos_err < g.damping_radius else g.damping_far
    vee2 = 0.0
    for a in range(3):
        v = 0.0
        for j in range(7):
            v += jh[a, j] * qd[j]
        vee2 += v * v
    vee = np.sqrt(vee2)
    if vee > g.speed_target:
        beta += g.speed_gain * (vee / g.speed_target - 1.0)
    return beta


@njit(cache=True)
def _integrate(q, qd, sol, proj, beta, post_acc, dt):  # pragma: no cover - compiled
    """Explicit Euler: q̈ = −sol₀ + α q̇ − sol₁ − β q̇ − post_acc; q += dt q̇; q̇ += dt q̈ (False: q̈ not finite)."""
    ok = True
    for j in range(7):
        qdd = -sol[j, 0] + proj * qd[j] - sol[j, 1] - beta * qd[j] - post_acc[j]
        if not np.isfinite(qdd):
            ok = False
        q[j] += dt * qd[j]
        qd[j] += dt * qdd
    return ok


@njit(cache=True)
def _max_abs(v):  # pragma: no cover - compiled
    """max |v_j| of a (7,) vector."""
    speed = 0.0
    for j in range(7):
        speed = max(speed, abs(v[j]))
    return speed


@njit(cache=True)
def _initial_speed(qd, v0):  # pragma: no cover - compiled
    """Rescale qd (7,) to at least speed v0 [rad/s] along its direction (after the first step)."""
    nrm = 0.0
    for j in range(7):
        nrm += qd[j] * qd[j]
    nrm = np.sqrt(nrm)
    if nrm > 0.0:
        for j in range(7):
            qd[j] = qd[j] / nrm * max(v0, nrm)


@njit(cache=True)
def _clamp_state(q, qd, lo, hi, v_max):  # pragma: no cover - compiled
    """Joint-speed limit (uniform rescale to max |q̇_j| ≤ v_max) and joint limits; returns the speed."""
    speed = _max_abs(qd)
    if speed > v_max:
        for j in range(7):
            qd[j] *= v_max / speed
        speed = v_max
    for j in range(7):
        if q[j] < lo[j]:
            q[j] = lo[j]
            qd[j] = max(qd[j], 0.0)
        elif q[j] > hi[j]:
            q[j] = hi[j]
            qd[j] = min(qd[j], 0.0)
    return speed


@njit(cache=True)
def _rollout(  # pragma: no cover - compiled
    q0, qd0, has_qd0, points, goal_rot, hand_offsets, posture, has_posture,
    sph, obs, chain, lo, hi, self_a, self_b, g, max_steps, out, stats,
):
    """The rollout of :meth:`FabricController.rollout`: writes out (max_steps + 1, 7) and stats (4,).

    Returns (steps, status). Per step: FK, waypoint progress, settle check, the leaves pulled back
    in a fixed order, one solve, energisation, damping, Euler integration, speed and joint limits.
    """
    n_sph = sph.frame.shape[0]
    n_obs = obs.box_centers.shape[0] + obs.cyl_centers.shape[0]
    frames = np.empty((chain.parents.shape[0], 4, 4))
    hp, jh, jh_prev = np.empty((3, 3)), np.empty((9, 7)), np.zeros((9, 7))
    jx_prev, have_prev = np.zeros((n_sph * n_obs, 7)), np.zeros((n_sph, n_obs), dtype=np.bool_)
    mm, rhs, mm_prev, post_acc = np.empty((7, 7)), np.empty((7, 2)), np.zeros((7, 7)), np.zeros(7)
    cs, js_all, js_step = np.empty((n_sph, 3)), np.empty((n_sph, 3, 7)), np.full(n_sph, -1, dtype=np.int64)
    q = q0.copy()
    qd = qd0.copy()
    out[0] = q
    n_wp = points.shape[0]
    min_clear, max_speed, wp, wp_time, settle_time, best_err, stall = 1e9, 0.0, 0, 0.0, 0.0, 1e9, 0.0
    status, pos_err, rot_err, step, first = NOT_CONVERGED, 0.0, 0.0, 0, not has_qd0
    while step < max_steps:
        fk_into(q, chain.parents, chain.origins, chain.joint_of, frames)
        _hand_points(frames, chain.eef, hand_offsets, hp, jh)
        wp, wp_time = _waypoint_progress(hp, points, wp, wp_time, g.lookahead, g.waypoint_timeout_s)
        pos_err, rot_err = _goal_errors(hp, frames[chain.eef], points[n_wp - 1, 0], goal_rot)
        if wp == n_wp - 1:
            done, best_err, stall = _settle(pos_err, rot_err, _max_abs(qd), settle_time, best_err, stall, g)
            if done >= 0:
                status = done
                break
        _reset(mm, rhs, g.base_inertia)
        _hand_attractors(mm, rhs, hp, jh, jh_prev, points[wp], qd, step, g)
        if has_posture:
            _posture(mm, rhs, post_acc, q, posture, jh, g)
        min_clear, collided = _obstacle_barriers(mm, rhs, frames, qd, sph, obs, jx_prev, have_prev, min_clear, g)
        if collided:
            status = COLLISION
            break
        if self_a.shape[0] > 0:
            _self_barriers(mm, rhs, frames, qd, sph, self_a, self_b, cs, js_all, js_step, step, g)
        _limit_barriers(mm, rhs, q, qd, lo, hi, g)
        sol = np.linalg.solve(mm, rhs)
        proj = _energy_rate(mm, mm_prev, sol, qd, step, g)
        beta = _damping(jh, qd, pos_err, g)
        if not _integrate(q, qd, sol, proj, beta, post_acc, g.dt):
            status = DIVERGED
            break
        if first:
            _initial_speed(qd, g.initial_speed)
            first = False
        max_speed = max(max_speed, _clamp_state(q, qd, lo, hi, g.speed_limit))
        step += 1
        out[step] = q
        if wp == n_wp - 1:
            settle_time += g.dt
        else:
            wp_time += g.dt
    stats[0], stats[1], stats[2], stats[3] = min_clear, max_speed, pos_err, rot_err
    return step, status


def robot_clearance(controller: FabricController, q: np.ndarray) -> np.ndarray:
    """Smallest sphere-obstacle distance (signed distance − radius) [m] per configuration (B,).

    Uses the controller's spheres and obstacles (the fabric's own collision model).
    """
    qb = np.array(np.asarray(q, dtype=np.float64).reshape(-1, 7), copy=True)  # writable: one numba specialisation
    ch = chain_arrays()
    sp = controller.spheres
    ob = controller.obstacles
    out = np.empty(qb.shape[0])
    _robot_clearance(
        qb, sp.frame, sp.center, sp.radius,
        ob.box_centers, ob.box_rot, ob.box_half, ob.cyl_centers, ob.cyl_rot, ob.cyl_radius, ob.cyl_half_height,
        ch.parents, ch.origins, ch.joint_of, out,
    )
    return out


@njit(cache=True)
def _robot_clearance(  # pragma: no cover - compiled
    qs, sph_frame, sph_center, sph_radius, box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh,
    parents, origins, joint_of, out,
):
    frames = np.empty((parents.shape[0], 4, 4))
    ps = np.empty(3)
    g = np.empty(3)
    n_box = box_c.shape[0]
    for b in range(qs.shape[0]):
        fk_into(qs[b], parents, origins, joint_of, frames)
        best = 1e9
        for si in range(sph_frame.shape[0]):
            f = sph_frame[si]
            transform_point(frames[f], sph_center[si], ps)
            for o in range(n_box):
                d = box_distance(ps, box_c[o], box_r[o], box_h[o], g) - sph_radius[si]
                if d < best:
                    best = d
            for o in range(cyl_c.shape[0]):
                d = cylinder_distance(ps, cyl_c[o], cyl_r[o], cyl_rad[o], cyl_hh[o], g) - sph_radius[si]
                if d < best:
                    best = d
        out[b] = best
