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

_P_NAMES = (
    "dt",
    "attractor_gain",
    "attractor_sharpness",
    "orientation_gain",
    "attractor_metric_far",
    "attractor_metric_near",
    "attractor_metric_radius",
    "damping_near",
    "damping_far",
    "damping_radius",
    "speed_target",
    "speed_gain",
    "barrier_gain",
    "barrier_power",
    "barrier_metric",
    "barrier_cutoff",
    "barrier_margin",
    "proximity_damping",
    "proximity_radius",
    "limit_gain",
    "limit_metric",
    "limit_cutoff",
    "limit_margin",
    "base_inertia",
    "speed_limit",
    "curvature_clip",
    "lookahead",
    "waypoint_timeout_s",
    "settle_timeout_s",
    "settle_position_tol",
    "settle_rotation_tol",
    "settle_speed_tol",
    "collision_abort",
    "initial_speed",
    "posture_gain",
    "posture_metric",
    "posture_sharpness",
    "posture_nullspace",
    "settle_stall_s",
    "self_barrier_gain",
    "self_barrier_metric",
    "self_barrier_cutoff",
    "self_barrier_margin",
    "posture_damping",
    "energy_metric",
)
_P = {name: i for i, name in enumerate(_P_NAMES)}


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


def _param(config: FabricConfig, name: str) -> float:
    """The compiled kernel's parameter `name` (energy_metric: 1.0 for "pulled_back", 0.0 for "euclidean")."""
    if name == "energy_metric":
        return 1.0 if config.energy_metric == "pulled_back" else 0.0
    return float(getattr(config, name))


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
        self._params = np.array([_param(c, n) for n in _P_NAMES])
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
        the hand attractor's when FK(posture_config) is the last waypoint). `qd0` (7,) [rad/s] sets the initial joint velocity (default: `initial_speed` along the first
        acceleration, as the reference).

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
        ch = chain_arrays()
        sp = self.spheres
        ob = self.obstacles
        lo = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 0])
        hi = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 1])
        stats = np.zeros(4)
        has_posture = posture_config is not None and c.posture_gain > 0
        posture = np.array(posture_config if has_posture else q0, dtype=np.float64, copy=True).reshape(7)
        params = self._params
        if posture_nullspace is not None:
            params = params.copy()
            params[_P["posture_nullspace"]] = 1.0 if posture_nullspace else 0.0
        has_qd0 = qd0 is not None
        qd_init = np.array(qd0 if has_qd0 else np.zeros(7), dtype=np.float64, copy=True).reshape(7)
        steps, status = _rollout(
            q0, qd_init, has_qd0, points, goal_rot, self.hand_offsets, posture, has_posture,
            sp.frame, sp.joints, sp.center, sp.radius,
            ob.box_centers, ob.box_rot, ob.box_half, ob.cyl_centers, ob.cyl_rot, ob.cyl_radius, ob.cyl_half_height,
            lo, hi, ch.parents, ch.origins, ch.joint_of, ch.eef,
            params, max_steps, out, stats, self.self_pairs[0], self.self_pairs[1],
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


@njit(cache=True)
def _rollout(  # pragma: no cover - compiled
    q0, qd0, has_qd0, points, goal_rot, hand_offsets, posture, has_posture,
    sph_frame, sph_joints, sph_center, sph_radius,
    box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh,
    lim_lo, lim_hi, parents, origins, joint_of, eef,
    prm, max_steps, out, stats, self_a, self_b,
):
    dt = prm[0]
    k_pos = prm[1]
    alpha = prm[2]
    k_ori = prm[3]
    m_far = prm[4]
    m_near = prm[5]
    m_sigma = prm[6]
    b_near = prm[7]
    b_far = prm[8]
    b_radius = prm[9]
    v_target = prm[10]
    k_speed = prm[11]
    kb = prm[12]
    pb = prm[13]
    lam_b = prm[14]
    cut_b = prm[15]
    margin_b = prm[16]
    b_prox = prm[17]
    r_prox = prm[18]
    kl = prm[19]
    lam_l = prm[20]
    cut_l = prm[21]
    margin_l = prm[22]
    base = prm[23]
    v_max = prm[24]
    c_clip = prm[25]
    lookahead = prm[26]
    wp_timeout = prm[27]
    settle_timeout = prm[28]
    tol_p = prm[29]
    tol_r = prm[30]
    tol_v = prm[31]
    abort_depth = prm[32]
    v0 = prm[33]
    k_post = prm[34]
    m_post = prm[35]
    a_post = prm[36]
    post_null = prm[37] > 0.5
    stall_s = prm[38]
    k_self = prm[39]
    lam_self = prm[40]
    cut_self = prm[41]
    margin_self = prm[42]
    post_lam = prm[43]
    energy_pb = prm[44] > 0.5
    n_self = self_a.shape[0]

    n_frames = parents.shape[0]
    n_wp = points.shape[0]
    n_sph = sph_frame.shape[0]
    n_box = box_c.shape[0]
    n_cyl = cyl_c.shape[0]
    n_obs = n_box + n_cyl

    frames = np.empty((n_frames, 4, 4))
    hp = np.empty((3, 3))
    jh = np.empty((3, 3, 7))
    jh_prev = np.zeros((3, 3, 7))
    jx_prev = np.zeros((n_sph, n_obs, 7))
    have_prev = np.zeros((n_sph, n_obs), dtype=np.bool_)
    ps = np.empty(3)
    js = np.empty((3, 7))
    grad = np.empty(3)
    jx = np.empty(7)
    mm = np.empty((7, 7))
    rhs = np.empty((7, 2))
    mm_prev = np.zeros((7, 7))
    post_acc = np.zeros(7)
    jj = np.empty((9, 9))
    jg = np.empty(9)
    cs = np.empty((n_sph, 3))
    js_all = np.empty((n_sph, 3, 7))
    js_step = np.full(n_sph, -1, dtype=np.int64)
    q = q0.copy()
    qd = qd0.copy()
    out[0] = q

    min_clear = 1e9
    max_speed = 0.0
    wp = 0
    wp_time = 0.0
    settle_time = 0.0
    best_err = 1e9
    stall = 0.0
    status = 1
    pos_err = 0.0
    rot_err = 0.0
    step = 0
    first = not has_qd0
    while step < max_steps:
        fk_into(q, parents, origins, joint_of, frames)
        # hand points and their Jacobians
        for k in range(3):
            transform_point(frames[eef], hand_offsets[k], hp[k])
            point_jacobian_into(frames, 7, hp[k], jh[k])
        # waypoint bookkeeping
        while wp < n_wp - 1:
            far = 0.0
            for k in range(3):
                d = 0.0
                for a in range(3):
                    e = hp[k, a] - points[wp, k, a]
                    d += e * e
                far = max(far, np.sqrt(d))
            if far < lookahead or wp_time >= wp_timeout:
                wp += 1
                wp_time = 0.0
            else:
                break
        # convergence on the final pose
        d = 0.0
        for a in range(3):
            e = hp[0, a] - points[n_wp - 1, 0, a]
            d += e * e
        pos_err = np.sqrt(d)
        tr = 0.0
        for a in range(3):
            for b in range(3):
                tr += frames[eef, a, b] * goal_rot[a, b]
        rot_err = np.arccos(min(1.0, max(-1.0, (tr - 1.0) / 2.0)))
        speed = 0.0
        for j in range(7):
            speed = max(speed, abs(qd[j]))
        if wp == n_wp - 1:
            if pos_err < tol_p and rot_err < tol_r and speed < tol_v:
                status = 0
                break
            if settle_time >= settle_timeout:
                status = 1
                break
            err = pos_err + 0.1 * rot_err
            if err < best_err - 1e-4:
                best_err = err
                stall = 0.0
            else:
                stall += dt
                if stall >= stall_s:
                    status = 1
                    break

        # ---- pull back the leaves: M, geometry force f (col 0), forcing (col 1)
        for a in range(7):
            for b in range(7):
                mm[a, b] = base if a == b else 0.0
            rhs[a, 0] = 0.0
            rhs[a, 1] = 0.0
        # attractor leaves (three hand points)
        for k in range(3):
            gain = k_pos if k == 0 else k_ori
            r2 = 0.0
            for a in range(3):
                e = hp[k, a] - points[wp, k, a]
                r2 += e * e
            r = np.sqrt(r2)
            m, s = attractor_leaf(r, gain, alpha, m_far, m_near, m_sigma)
            for a in range(3):
                curv = 0.0
                if step > 0:
                    for j in range(7):
                        curv += (jh[k, a, j] - jh_prev[k, a, j]) * qd[j]
                    curv /= dt
                    curv = min(c_clip, max(-c_clip, curv))
                grad_a = s * (hp[k, a] - points[wp, k, a])
                for i in range(7):
                    jia = jh[k, a, i]
                    rhs[i, 0] += jia * m * curv
                    rhs[i, 1] += jia * grad_a
                    for j in range(7):
                        mm[i, j] += m * jia * jh[k, a, j]
            for a in range(3):
                for j in range(7):
                    jh_prev[k, a, j] = jh[k, a, j]
        # posture leaf: x = q − q_posture, constant weight; in the hand Jacobian's null space
        # (N g = g − Jᵀ (J Jᵀ + λ² I)⁻¹ J g, J the 9×7 hand-point Jacobian, added as an
        # acceleration) or a plain attractor leaf pulled back through M
        if has_posture:
            r2 = 0.0
            for j in range(7):
                e = q[j] - posture[j]
                r2 += e * e
            r = np.sqrt(r2)
            m, s = attractor_leaf(r, k_post, a_post, m_post, m_post, 1.0)
            if post_null:
                for u in range(9):
                    ku = u // 3
                    au = u % 3
                    acc = 0.0
                    for j in range(7):
                        acc += jh[ku, au, j] * s * (q[j] - posture[j])
                    jg[u] = acc
                    for v in range(9):
                        kv = v // 3
                        av = v % 3
                        acc = 0.0
                        for j in range(7):
                            acc += jh[ku, au, j] * jh[kv, av, j]
                        jj[u, v] = acc + (post_lam * post_lam if u == v else 0.0)
                y = np.linalg.solve(jj, jg)
                for j in range(7):
                    acc = s * (q[j] - posture[j])
                    for u in range(9):
                        acc -= jh[u // 3, u % 3, j] * y[u]
                    post_acc[j] = acc
            else:
                for j in range(7):
                    mm[j, j] += m
                    rhs[j, 1] += s * (q[j] - posture[j])
        # obstacle barriers: every sphere x every obstacle
        collided = False
        for si in range(n_sph):
            f = sph_frame[si]
            transform_point(frames[f], sph_center[si], ps)
            jac_done = False
            for oi in range(n_obs):
                # cheap cull: the obstacle's bounding sphere is beyond the cut-off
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
                lower = np.sqrt(bc0 * bc0 + bc1 * bc1 + bc2 * bc2) - bound - sph_radius[si]
                if lower - margin_b >= cut_b:
                    have_prev[si, oi] = False
                    continue
                if oi < n_box:
                    dist = box_distance(ps, box_c[oi], box_r[oi], box_h[oi], grad)
                else:
                    ci = oi - n_box
                    dist = cylinder_distance(ps, cyl_c[ci], cyl_r[ci], cyl_rad[ci], cyl_hh[ci], grad)
                clear = dist - sph_radius[si]
                if clear < min_clear:
                    min_clear = clear
                if clear < -abort_depth:
                    collided = True
                x = clear - margin_b
                if x >= cut_b:
                    have_prev[si, oi] = False
                    continue
                if not jac_done:
                    point_jacobian_into(frames, sph_joints[si], ps, js)
                    jac_done = True
                xd = 0.0
                for j in range(7):
                    jx[j] = grad[0] * js[0, j] + grad[1] * js[1, j] + grad[2] * js[2, j]
                    xd += jx[j] * qd[j]
                curv = 0.0
                if have_prev[si, oi]:
                    for j in range(7):
                        curv += (jx[j] - jx_prev[si, oi, j]) * qd[j]
                    curv /= dt
                    curv = min(c_clip, max(-c_clip, curv))
                for j in range(7):
                    jx_prev[si, oi, j] = jx[j]
                have_prev[si, oi] = True
                m, fl = barrier_leaf(x, xd, kb, pb, lam_b, cut_b)
                if m == 0.0:
                    continue
                damp = 0.0
                if x < r_prox:
                    damp = m * b_prox * (1.0 - max(x, 0.0) / r_prox) * xd
                for i in range(7):
                    rhs[i, 0] += jx[i] * (fl + m * curv)
                    rhs[i, 1] += jx[i] * damp
                    for j in range(7):
                        mm[i, j] += m * jx[i] * jx[j]
        if collided:
            status = 2
            break
        # self-collision barriers: x = |c_a − c_b| − r_a − r_b − margin, J = nᵀ (J_a − J_b), J̇ ≈ 0
        if n_self > 0:
            for si in range(n_sph):
                f = sph_frame[si]
                transform_point(frames[f], sph_center[si], cs[si])
            for pi in range(n_self):
                sa = self_a[pi]
                sb = self_b[pi]
                d0 = cs[sa, 0] - cs[sb, 0]
                d1 = cs[sa, 1] - cs[sb, 1]
                d2 = cs[sa, 2] - cs[sb, 2]
                dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                x = dist - sph_radius[sa] - sph_radius[sb] - margin_self
                if x >= cut_self or dist < 1e-9:
                    continue
                for s2 in (sa, sb):
                    if js_step[s2] != step:
                        point_jacobian_into(frames, sph_joints[s2], cs[s2], js_all[s2])
                        js_step[s2] = step
                xd = 0.0
                for j in range(7):
                    jx[j] = (
                        d0 * (js_all[sa, 0, j] - js_all[sb, 0, j])
                        + d1 * (js_all[sa, 1, j] - js_all[sb, 1, j])
                        + d2 * (js_all[sa, 2, j] - js_all[sb, 2, j])
                    ) / dist
                    xd += jx[j] * qd[j]
                m, fl = barrier_leaf(x, xd, k_self, pb, lam_self, cut_self)
                if m == 0.0:
                    continue
                damp = 0.0
                if x < r_prox:
                    damp = m * b_prox * (1.0 - max(x, 0.0) / r_prox) * xd
                for i in range(7):
                    rhs[i, 0] += jx[i] * fl
                    rhs[i, 1] += jx[i] * damp
                    for j in range(7):
                        mm[i, j] += m * jx[i] * jx[j]
        # joint-limit barriers (J = ±e_j, J̇ = 0)
        for j in range(7):
            m, fl = barrier_leaf(q[j] - lim_lo[j] - margin_l, qd[j], kl, pb, lam_l, cut_l)
            mm[j, j] += m
            rhs[j, 0] += fl
            m, fl = barrier_leaf(lim_hi[j] - margin_l - q[j], -qd[j], kl, pb, lam_l, cut_l)
            mm[j, j] += m
            rhs[j, 0] -= fl
        sol = np.linalg.solve(mm, rhs)
        # energise the geometry q̈_g = −sol[:, 0]: q̈ = q̈_g + α q̇ keeps the energy constant
        if energy_pb:
            # ½ q̇ᵀ M q̇: α = (q̇ᵀ M sol₀ − ½ q̇ᵀ Ṁ q̇) / (q̇ᵀ M q̇), Ṁ ≈ (M_t − M_{t−1}) / dt
            vv = 0.0
            vg = 0.0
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
            # explicit Euler: a step never reverses the velocity (|α| dt ≤ 0.5)
            proj = min(0.5 / dt, max(-0.5 / dt, proj))
            for a in range(7):
                for b in range(7):
                    mm_prev[a, b] = mm[a, b]
        else:
            # ½‖q̇‖²: remove the geometry's component along q̇
            vv = 0.0
            vg = 0.0
            for j in range(7):
                vv += qd[j] * qd[j]
                vg += qd[j] * sol[j, 0]
            proj = vg / vv if vv > 1e-12 else 0.0
        # damping: stronger near the goal, plus speed control on the hand speed
        beta = b_near if pos_err < b_radius else b_far
        vee2 = 0.0
        for a in range(3):
            v = 0.0
            for j in range(7):
                v += jh[0, a, j] * qd[j]
            vee2 += v * v
        vee = np.sqrt(vee2)
        if vee > v_target:
            beta += k_speed * (vee / v_target - 1.0)
        ok = True
        for j in range(7):
            qdd = -sol[j, 0] + proj * qd[j] - sol[j, 1] - beta * qd[j] - post_acc[j]
            if not np.isfinite(qdd):
                ok = False
            q[j] += dt * qd[j]
            qd[j] += dt * qdd
        if not ok:
            status = 3
            break
        if first:
            # initial velocity: `initial_speed` along the first attractor acceleration
            nrm = 0.0
            for j in range(7):
                nrm += qd[j] * qd[j]
            nrm = np.sqrt(nrm)
            if nrm > 0.0:
                for j in range(7):
                    qd[j] = qd[j] / nrm * max(v0, nrm)
            first = False
        # joint-speed limit and joint limits
        speed = 0.0
        for j in range(7):
            speed = max(speed, abs(qd[j]))
        if speed > v_max:
            for j in range(7):
                qd[j] *= v_max / speed
            speed = v_max
        max_speed = max(max_speed, speed)
        for j in range(7):
            if q[j] < lim_lo[j]:
                q[j] = lim_lo[j]
                qd[j] = max(qd[j], 0.0)
            elif q[j] > lim_hi[j]:
                q[j] = lim_hi[j]
                qd[j] = min(qd[j], 0.0)
        step += 1
        out[step] = q
        if wp == n_wp - 1:
            settle_time += dt
        else:
            wp_time += dt
    stats[0] = min_clear
    stats[1] = max_speed
    stats[2] = pos_err
    stats[3] = rot_err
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
