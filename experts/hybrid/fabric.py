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

from experts.hybrid.chain import chain_arrays, fk_into, joints_moving
from experts.hybrid.config import FabricConfig
from experts.hybrid.leaves import (
    box_distance,
    cylinder_distance,
    hand_attractors,
    hand_points_into,
    limit_barriers,
    obstacle_barriers,
    point_distance,
    posture_leaf,
    reset_pullback,
    self_barriers,
    transform_point,
)
from experts.hybrid.obstacles import PackedObstacles, pack_obstacles
from robot.constants import FINGER_WIDTH, REAL_JOINT_LIMITS, data_path
from robot.kinematics import LINK_NAMES, check_finger_width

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
    stuck_abort_s: float
    stuck_distance_m: float
    stuck_progress_m: float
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
        finger_width: opening of each finger [m] (robot.kinematics.FINGER_WIDTH_RANGE) the finger
            spheres sit at; a rollout or :func:`robot_clearance` may override it per call.
    """

    def __init__(self, obstacles, config: FabricConfig | None = None, spheres: RobotSpheres | None = None,
                 finger_width: float = FINGER_WIDTH):
        self.config = config if config is not None else FabricConfig()
        self.finger_width = check_finger_width(finger_width)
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
        finger_width: float | None = None,
    ) -> FabricResult:
        """Follow waypoints (N, 4, 4) `T_gripper_in_base` from q0 (7,) and settle on the last one.

        `posture_config` (7,) switches on the posture leaf: a joint-space attractor toward it with a
        constant weight (`posture_gain`), projected onto the null space of the hand Jacobian when
        `posture_nullspace` (then it only chooses the redundancy, e.g. keeps the start's elbow, and
        never pulls the hand off the waypoints; `posture_nullspace` overrides the config's choice:
        False makes it a plain attractor leaf, a conservative potential whose minimum agrees with
        the hand attractor's when FK(posture_config) is the last waypoint). `qd0` (7,) [rad/s] sets
        the initial joint velocity (default: `initial_speed` along the first acceleration, as the
        reference). `finger_width` [m] places the finger spheres (default: the controller's).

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
        chain = chain_arrays(self.finger_width if finger_width is None else finger_width)
        steps, status = _rollout(
            q0, qd_init, has_qd0, points, goal_rot, self.hand_offsets, posture, has_posture,
            self.spheres, self.obstacles, chain, lo, hi, self.self_pairs[0], self.self_pairs[1],
            gains, max_steps, out, stats,
        )
        return FabricResult(path=out[: steps + 1].copy(), status=int(status), steps=int(steps),
                            min_clearance=float(stats[0]), max_speed=float(stats[1]),
                            position_error=float(stats[2]), rotation_error=float(stats[3]))


# ---- the compiled kernel -----------------------------------------------------------------------
# The pulled-back leaves live in experts.hybrid.leaves; each adds its terms to the metric M (7, 7)
# `mm` and the right-hand side `rhs` (7, 2): column 0 the geometry force Σ Jᵢᵀ (fᵢ + Mᵢ J̇ᵢ q̇),
# column 1 the forcing (potential gradients and proximity damping). :func:`_rollout` calls them in
# a fixed order (attractors, posture, obstacles, self, limits): floating-point sums depend on it.
# Below: the step's bookkeeping (waypoints, settle), energisation, damping and integration.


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
            far = max(far, point_distance(hp[k], points[wp, k]))
        if far < lookahead or wp_time >= timeout:
            wp += 1
            wp_time = 0.0
        else:
            break
    return wp, wp_time


@njit(cache=True)
def _goal_errors(hp, frame_eef, goal_point, goal_rot):  # pragma: no cover - compiled
    """(position error [m] of the hand origin to goal_point (3,), rotation angle [rad] to goal_rot (3, 3))."""
    pos_err = point_distance(hp[0], goal_point)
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
    stuck_ref, stuck_best, stuck_time = np.inf, np.inf, 0.0
    stuck_s, stuck_dist, stuck_prog = g.stuck_abort_s, g.stuck_distance_m, g.stuck_progress_m
    while step < max_steps:
        fk_into(q, chain.parents, chain.origins, chain.joint_of, frames)
        hand_points_into(frames, chain.eef, hand_offsets, hp, jh)
        wp_before, time_before = wp, wp_time
        wp, wp_time = _waypoint_progress(hp, points, wp, wp_time, g.lookahead, g.waypoint_timeout_s)
        pos_err, rot_err = _goal_errors(hp, frames[chain.eef], points[n_wp - 1, 0], goal_rot)
        if stuck_s > 0.0:  # `stuck_abort_s`: far from the target, reaching no waypoint, not getting closer
            stuck_best = min(stuck_best, pos_err)
            # a waypoint passed within `lookahead` (not on its timeout): the hand follows the plan,
            # which may lead away from the target first (out of a cubby), so it is not stuck
            reached = wp > wp_before and (time_before < g.waypoint_timeout_s or wp > wp_before + 1)
            if reached or pos_err < stuck_ref - stuck_prog:
                stuck_ref, stuck_time = pos_err, 0.0
            else:
                stuck_time += g.dt
                if stuck_time >= stuck_s and stuck_best > stuck_dist:
                    break  # NOT_CONVERGED: far from the target and no longer getting closer
        if wp == n_wp - 1:
            done, best_err, stall = _settle(pos_err, rot_err, _max_abs(qd), settle_time, best_err, stall, g)
            if done >= 0:
                status = done
                break
        reset_pullback(mm, rhs, g.base_inertia)
        hand_attractors(mm, rhs, hp, jh, jh_prev, points[wp], qd, step, g)
        if has_posture:
            posture_leaf(mm, rhs, post_acc, q, posture, jh, g)
        min_clear, collided = obstacle_barriers(mm, rhs, frames, qd, sph, obs, jx_prev, have_prev, min_clear, g)
        if collided:
            status = COLLISION
            break
        if self_a.shape[0] > 0:
            self_barriers(mm, rhs, frames, qd, sph, self_a, self_b, cs, js_all, js_step, step, g)
        limit_barriers(mm, rhs, q, qd, lo, hi, g)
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
        settle_time, wp_time = (settle_time + g.dt, wp_time) if wp == n_wp - 1 else (settle_time, wp_time + g.dt)
    stats[0], stats[1], stats[2], stats[3] = min_clear, max_speed, pos_err, rot_err
    return step, status


def robot_clearance(controller: FabricController, q: np.ndarray, finger_width: float | None = None) -> np.ndarray:
    """Smallest sphere-obstacle distance (signed distance − radius) [m] per configuration (B,).

    Uses the controller's spheres and obstacles (the fabric's own collision model), the finger
    spheres at `finger_width` [m] (default: the controller's).
    """
    qb = np.array(np.asarray(q, dtype=np.float64).reshape(-1, 7), copy=True)  # writable: one numba specialisation
    ch = chain_arrays(controller.finger_width if finger_width is None else finger_width)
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
    n_box = box_c.shape[0]
    for b in range(qs.shape[0]):
        fk_into(qs[b], parents, origins, joint_of, frames)
        best = 1e9
        for si in range(sph_frame.shape[0]):
            f = sph_frame[si]
            p0, p1, p2 = transform_point(frames, f, sph_center, si)
            for o in range(n_box):
                d = box_distance(p0, p1, p2, box_c, box_r, box_h, o)[0] - sph_radius[si]
                if d < best:
                    best = d
            for o in range(cyl_c.shape[0]):
                d = cylinder_distance(p0, p1, p2, cyl_c, cyl_r, cyl_rad, cyl_hh, o)[0] - sph_radius[si]
                if d < best:
                    best = d
        out[b] = best
