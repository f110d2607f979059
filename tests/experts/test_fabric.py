"""The geometric fabric controller: convergence, barriers, joint limits, speed and energy."""

from __future__ import annotations

import numpy as np
import pytest

from experts.hybrid.chain import chain_arrays, fk_into, point_jacobian_into
from experts.hybrid.config import FabricConfig
from experts.hybrid.fabric import CONVERGED, NOT_CONVERGED, FabricController, robot_clearance
from experts.hybrid.leaves import box_distance, cylinder_distance
from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.kinematics import eef_pose, fk, point_jacobian
from robot.primitives import Cuboid, Cylinder, Obstacles
from robot.transforms import quat_to_matrix, rotation_angle

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)


def _reachable_goals(n: int, seed: int, spread: float = 0.8) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    goals = []
    lo, hi = REAL_JOINT_LIMITS[:, 0] + 0.1, REAL_JOINT_LIMITS[:, 1] - 0.1
    while len(goals) < n:
        q = Q0 + rng.uniform(-spread, spread, 7)
        if np.all((q > lo) & (q < hi)):
            goals.append(q)
    return goals


def test_chain_fk_and_jacobian_match_robot_kinematics():
    ch = chain_arrays()
    rng = np.random.default_rng(3)
    frames = np.empty((len(ch.parents), 4, 4))
    jac = np.empty((3, 7))
    for q in rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], size=(20, 7)):
        fk_into(q, ch.parents, ch.origins, ch.joint_of, frames)
        ref = fk(q)
        assert np.abs(frames - ref).max() < 1e-12
        p = frames[ch.eef, :3, 3].copy()
        point_jacobian_into(frames, 7, p, jac)
        assert np.abs(jac - point_jacobian(ref[None], ch.eef, p[None, None])[0, 0]).max() < 1e-12


def test_primitive_distances_match_sdf_and_gradients_are_unit_normals():
    rng = np.random.default_rng(0)
    box = Cuboid(center=np.array([0.4, 0.1, 0.3]), dims=np.array([0.2, 0.3, 0.1]), quat=np.array([0.9, 0.1, 0.3, -0.2]))
    cyl = Cylinder(center=np.array([0.2, -0.3, 0.5]), radius=0.07, height=0.3, quat=np.array([0.8, -0.3, 0.1, 0.4]))
    pts = rng.uniform(-0.2, 0.2, size=(300, 3))
    g = np.empty(3)
    for prim, fn, args in (
        (box, box_distance, (box.center, quat_to_matrix(box.quat), box.dims / 2)),
        (cyl, cylinder_distance, (cyl.center, quat_to_matrix(cyl.quat), cyl.radius, cyl.height / 2)),
    ):
        ref = prim.sdf(pts + prim.center)
        for p, d_ref in zip(pts + prim.center, ref):
            d = fn(p, *args, g)
            assert d == pytest.approx(d_ref, abs=1e-9)
            assert np.linalg.norm(g) == pytest.approx(1.0, abs=1e-9)
            # the gradient is the direction of steepest increase: a small step along it adds ~h
            h = 1e-4
            assert fn(p + h * g, *args, np.empty(3)) - d == pytest.approx(h, abs=2e-5)


def test_converges_to_reachable_poses_in_free_space():
    fc = FabricController(Obstacles())
    for q_goal in _reachable_goals(6, seed=1):
        goal = eef_pose(q_goal)
        res = fc.rollout(Q0, goal[None])
        assert res.status in (CONVERGED, NOT_CONVERGED), res.status_name
        poses = eef_pose(res.path)
        err = np.linalg.norm(poses[:, :3, 3] - goal[:3, 3], axis=1)
        assert err[-1] < 0.01
        assert np.degrees(rotation_angle(poses[-1, :3, :3], goal[:3, :3])) < 15.0
        # the position error falls: the end is far below the start and the tail is monotone-ish
        assert err[-1] < 0.05 * err[0]
        assert err[len(err) // 2] < err[0]
    converged = [fc.rollout(Q0, eef_pose(q)[None]).status == CONVERGED for q in _reachable_goals(6, seed=1)]
    assert sum(converged) >= 5


def test_waypoints_are_followed_to_the_last_one():
    fc = FabricController(Obstacles())
    q_goal = _reachable_goals(1, seed=5)[0]
    start, goal = eef_pose(Q0), eef_pose(q_goal)
    # a detour through a raised midpoint, same orientation as the goal
    mid = goal.copy()
    mid[:3, 3] = (start[:3, 3] + goal[:3, 3]) / 2
    mid[2, 3] = max(start[2, 3], goal[2, 3]) + 0.25
    t = np.linspace(0, 1, 50)[:, None]
    path = np.concatenate([start[:3, 3] + t * (mid[:3, 3] - start[:3, 3]), mid[:3, 3] + t * (goal[:3, 3] - mid[:3, 3])])
    wps = np.repeat(goal[None], len(path), axis=0)
    wps[:, :3, 3] = path
    res = fc.rollout(Q0, wps)
    hand = eef_pose(res.path)[:, :3, 3]
    assert hand[:, 2].max() > max(start[2, 3], goal[2, 3]) + 0.08  # it went up towards the midpoint
    assert np.linalg.norm(hand[-1] - goal[:3, 3]) < 0.01


def _blocked_problem():
    start = eef_pose(Q0)
    goal = start.copy()
    goal[:3, 3] += np.array([0.0, 0.4, 0.0])
    box = Cuboid(center=(start[:3, 3] + goal[:3, 3]) / 2, dims=np.array([0.25, 0.04, 0.25]))
    return goal, Obstacles.from_primitives([box])


def test_barrier_keeps_spheres_out_of_a_box_in_the_way():
    goal, obstacles = _blocked_problem()
    checker = SphereChecker(obstacles)
    fc = FabricController(obstacles)
    res = fc.rollout(Q0, goal[None])
    assert res.min_clearance > 0.0
    assert robot_clearance(fc, res.path).min() > 0.0
    assert not checker.env_collision(res.path).any()
    # the same rollout without the barrier leaves drives the arm into the box
    off = FabricController(obstacles, FabricConfig(barrier_gain=0.0, barrier_metric=0.0, proximity_damping=0.0))
    res_off = off.rollout(Q0, goal[None])
    assert checker.env_collision(res_off.path).any() or res_off.min_clearance < 0.0


def test_joint_limits_are_respected():
    # the posture leaf pulls joint 4 towards +0.3 rad, beyond its upper limit (−0.0698): the limit
    # barrier must stop it inside the limit, short of the integrator's hard clamp
    q_goal = Q0.copy()
    q_goal[3] = 0.3
    goal = eef_pose(q_goal)[None]
    cfg = FabricConfig(posture_gain=200.0, posture_metric=1.0, posture_nullspace=False, attractor_gain=1.0, orientation_gain=1.0)
    res = FabricController(Obstacles(), cfg).rollout(Q0, goal, posture_config=q_goal)
    assert np.all(res.path >= REAL_JOINT_LIMITS[:, 0]) and np.all(res.path <= REAL_JOINT_LIMITS[:, 1])
    upper = REAL_JOINT_LIMITS[3, 1]
    assert res.path[:, 3].max() < upper - 1e-3
    assert res.path[:, 3].max() > upper - 0.2  # it did go towards the limit
    # without the limit leaves only the hard clamp holds the joint: it sits on the limit
    raw = FabricConfig(posture_gain=200.0, posture_metric=1.0, posture_nullspace=False, attractor_gain=1.0, orientation_gain=1.0, limit_gain=0.0, limit_metric=0.0)
    clamped = FabricController(Obstacles(), raw).rollout(Q0, goal, posture_config=q_goal)
    assert clamped.path[:, 3].max() == pytest.approx(upper, abs=1e-12)


def test_speed_is_bounded_by_the_joint_speed_limit():
    cfg = FabricConfig(attractor_gain=2000.0, orientation_gain=2000.0, damping_far=0.0, damping_near=0.0, speed_gain=0.0)
    fc = FabricController(Obstacles(), cfg)
    q_goal = _reachable_goals(1, seed=7, spread=1.2)[0]
    res = fc.rollout(Q0, eef_pose(q_goal)[None])
    speed = np.abs(np.diff(res.path, axis=0)).max(axis=1) / cfg.dt
    assert speed.max() <= cfg.speed_limit + 1e-9
    assert res.max_speed == pytest.approx(cfg.speed_limit)  # the limit was hit: the clamp acted


def test_energised_geometry_conserves_speed_and_damping_dissipates_it():
    qd0 = np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.2, 0.3])
    goal = eef_pose(_reachable_goals(1, seed=2)[0])[None]  # never reached: no attractor
    free = FabricConfig(
        attractor_gain=0.0, orientation_gain=0.0, damping_far=0.0, damping_near=0.0, speed_gain=0.0,
        settle_stall_s=0.2, settle_timeout_s=0.2, limit_gain=0.0, limit_metric=0.0, settle_speed_tol=1e-9,
    )
    res = FabricController(Obstacles(), free).rollout(Q0, goal, qd0=qd0)
    speed = np.linalg.norm(np.diff(res.path, axis=0), axis=1) / free.dt
    assert res.steps >= 30
    # no forcing, no damping: only the energised curvature terms act, which bend but keep |q̇|
    assert np.abs(speed - np.linalg.norm(qd0)).max() < 0.02 * np.linalg.norm(qd0)
    damped = FabricConfig(
        attractor_gain=0.0, orientation_gain=0.0, damping_far=5.0, damping_near=5.0, speed_gain=0.0,
        settle_stall_s=0.2, settle_timeout_s=0.2, limit_gain=0.0, limit_metric=0.0, settle_speed_tol=1e-9,
    )
    res_d = FabricController(Obstacles(), damped).rollout(Q0, goal, qd0=qd0)
    speed_d = np.linalg.norm(np.diff(res_d.path, axis=0), axis=1) / damped.dt
    assert np.all(np.diff(speed_d) < 0)
    t = np.arange(1, len(speed_d) + 1) * damped.dt
    # ‖q̇‖ ≈ ‖q̇₀‖ e^{−βt} (explicit Euler: (1 − βdt)^k)
    assert speed_d[-1] == pytest.approx(np.linalg.norm(qd0) * (1 - 5.0 * damped.dt) ** len(speed_d), rel=0.03)
    assert t[-1] > 0.1


def test_config_validation_names_the_field():
    from experts.exceptions import ExpertConfigError

    with pytest.raises(ExpertConfigError, match="FabricConfig.dt"):
        FabricConfig(dt=0.0)
    with pytest.raises(ExpertConfigError, match="speed_limit"):
        FabricConfig(speed_limit=-1.0)


def test_self_barriers_keep_the_gripper_off_the_forearm():
    """A target that folds the hand into links 1-5: with the self barriers the gripper spheres stay
    (within 2 mm) off them, without them (gain 0) the rollout drives them 3-6 cm into each other."""
    from experts.hybrid.config import FabricConfig
    from experts.hybrid.fabric import FabricController, load_robot_spheres, self_barrier_pairs
    from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
    from robot.kinematics import eef_pose, fk
    from robot.primitives import Cuboid, Obstacles

    sp = load_robot_spheres()
    pa, pb = self_barrier_pairs(sp)
    assert pa.size > 0

    def pair_min(qs):
        frames = fk(qs)[:, sp.frame]
        c = np.einsum("bsij,sj->bsi", frames[..., :3, :3], sp.center) + frames[..., :3, 3]
        return (np.linalg.norm(c[:, pa] - c[:, pb], axis=-1) - sp.radius[pa] - sp.radius[pb]).min(axis=1)

    q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
    assert pair_min(q0[None])[0] > 0.02
    rng = np.random.default_rng(0)
    qs = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], size=(2000, 7))
    qs[:, :3] = q0[:3]
    folded = qs[pair_min(qs) < -0.02][:3]
    assert len(folded) == 3
    far = Obstacles.from_primitives([Cuboid(center=[3.0, 3.0, 3.0], dims=[0.1, 0.1, 0.1])])
    # a plain posture attractor toward the folded configuration (its minimum is the target's) drives the fold
    on = FabricController(far, FabricConfig(posture_gain=40.0))
    off = FabricController(far, FabricConfig(posture_gain=40.0, self_barrier_gain=0.0))
    for q in folded:
        target = eef_pose(q[None])
        assert pair_min(on.rollout(q0, target, q, posture_nullspace=False).path).min() > -0.002
        assert pair_min(off.rollout(q0, target, q, posture_nullspace=False).path).min() < -0.02


def _attractor_power(fc, path, target, steps):
    """Oracle for the energy balance of an undamped, attractor-only rollout (docs/derivations.md §6).

    Independent of the kernel: hand points from robot.kinematics FK, their Jacobians by central
    differences, the attractor metric M and potential gradient ∇ψ rebuilt from the config. Returns
    the per-step power residual P_t = q̇ᵀ M q̈ + ½ q̇ᵀ Ṁ q̇ + ∇ψᵀ q̇ (= dH/dt for H = ½ q̇ᵀ M q̇ + ψ) and
    the potential's power ∇ψᵀ q̇, over `steps` steps from the third (explicit Euler:
    q̇_t = (q_{t+1} − q_t)/dt exactly).
    """
    c = fc.config
    goal = fc.hand_points(target[None])[0]
    q = path[:-1]
    qd = np.diff(path, axis=0) / c.dt

    def pts(qs):
        return fc.hand_points(eef_pose(qs))

    p, eps = pts(q), 1e-6
    jac = np.stack([(pts(q + eps * np.eye(7)[j]) - pts(q - eps * np.eye(7)[j])) / (2 * eps) for j in range(7)], axis=-1)
    metric = np.broadcast_to(c.base_inertia * np.eye(7), (len(q), 7, 7)).copy()
    grad = np.zeros((len(q), 7))
    for k in range(3):
        gain = c.attractor_gain if k == 0 else c.orientation_gain
        x = p[:, k] - goal[k]
        r = np.linalg.norm(x, axis=1)
        m = (c.attractor_metric_near - c.attractor_metric_far) * np.exp(-((r / c.attractor_metric_radius) ** 2)) + c.attractor_metric_far
        metric += m[:, None, None] * np.einsum("bai,baj->bij", jac[:, k], jac[:, k])
        grad += np.einsum("bai,ba->bi", jac[:, k], (gain * np.tanh(c.attractor_sharpness * r) / r)[:, None] * x)
    t = np.arange(2, 2 + steps)
    qdd = (qd[t + 1] - qd[t]) / c.dt
    work = np.einsum("bi,bi->b", grad[t], qd[t])
    residual = (np.einsum("bi,bij,bj->b", qd[t], metric[t], qdd)
                + 0.5 * np.einsum("bi,bij,bj->b", qd[t], metric[t] - metric[t - 1], qd[t]) / c.dt + work)
    return residual, work


def test_pulled_back_energisation_keeps_the_energy_balance_and_euclidean_does_not():
    """Issue 14 item 6: with the forcing through M⁻¹, energising with ½ q̇ᵀ M q̇ (and its Ṁ term)
    makes H = ½ q̇ᵀ M q̇ + ψ constant without damping (dH/dt = 0 up to rounding), so with damping
    it can only fall; the Euclidean ½‖q̇‖² of before leaves a residual of the order of the
    potential's own power."""
    far = Obstacles.from_primitives([Cuboid(center=[3.0, 3.0, 3.0], dims=[0.1, 0.1, 0.1])])
    q_goal = Q0 + np.random.default_rng(0).uniform(-0.6, 0.6, 7)
    target = eef_pose(q_goal[None])[0]
    rel = {}
    for metric in ("pulled_back", "euclidean"):
        cfg = FabricConfig(energy_metric=metric, damping_far=0.0, damping_near=0.0, speed_gain=0.0, limit_gain=0.0,
                           limit_metric=0.0, self_barrier_gain=0.0, speed_limit=100.0, settle_timeout_s=0.1)
        fc = FabricController(far, cfg)
        res = fc.rollout(Q0, target[None], qd0=np.full(7, 0.05))
        residual, work = _attractor_power(fc, res.path, target, steps=10)
        rel[metric] = np.abs(residual).sum() / np.abs(work).sum()
    assert rel["pulled_back"] < 1e-4, rel
    assert rel["euclidean"] > 1e-2, rel
