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
    # the packed layout of experts.hybrid.obstacles (one primitive, index 0)
    for prim, fn, args in (
        (box, box_distance, (box.center[None], quat_to_matrix(box.quat)[None], (box.dims / 2)[None], 0)),
        (cyl, cylinder_distance, (cyl.center[None], quat_to_matrix(cyl.quat)[None], np.array([cyl.radius]),
                                  np.array([cyl.height / 2]), 0)),
    ):
        ref = prim.sdf(pts + prim.center)
        for p, d_ref in zip(pts + prim.center, ref):
            d, *g = fn(*p, *args)
            g = np.array(g)
            assert d == pytest.approx(d_ref, abs=1e-9)
            assert np.linalg.norm(g) == pytest.approx(1.0, abs=1e-9)
            # the gradient is the direction of steepest increase: a small step along it adds ~h
            h = 1e-4
            assert fn(*(p + h * g), *args)[0] - d == pytest.approx(h, abs=2e-5)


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


# ---- the kernel's leaves, one at a time (experts/hybrid/fabric.py) -------------------------------

from experts.hybrid import fabric as fk_mod  # noqa: E402
from experts.hybrid import leaves as lv_mod  # noqa: E402
from experts.hybrid.obstacles import pack_obstacles  # noqa: E402


def _frames(q):
    ch = chain_arrays()
    frames = np.empty((len(ch.parents), 4, 4))
    fk_into(np.asarray(q, dtype=np.float64), ch.parents, ch.origins, ch.joint_of, frames)
    return frames


def _hand(fc, q):
    frames = _frames(q)
    hp = np.empty((3, 3))
    jh = np.empty((9, 7))
    lv_mod.hand_points_into(frames, chain_arrays().eef, fc.hand_offsets, hp, jh)
    return frames, hp, jh


def _empty_lhs(g):
    mm = np.empty((7, 7))
    rhs = np.empty((7, 2))
    lv_mod.reset_pullback(mm, rhs, g.base_inertia)
    return mm, rhs


def _num_grad(fn, q, h=1e-6):
    return np.array([(fn(q + h * e) - fn(q - h * e)) / (2 * h) for e in np.eye(7)])


def test_fabric_gains_map_one_to_one_onto_the_config_fields():
    import dataclasses

    cfg_fields = {f.name for f in dataclasses.fields(FabricConfig)}
    assert set(fk_mod.GAIN_FIELDS).isdisjoint(fk_mod.PYTHON_ONLY_FIELDS)
    assert set(fk_mod.GAIN_FIELDS) | set(fk_mod.PYTHON_ONLY_FIELDS) == cfg_fields
    values = list(fk_mod.GAIN_FIELDS.values())
    assert len(set(values)) == len(values) and set(values) == set(fk_mod.FabricGains._fields)
    cfg = FabricConfig(barrier_gain=3.5, limit_margin=0.02, posture_nullspace=False, energy_metric="euclidean")
    g = fk_mod.fabric_gains(cfg)
    for cfg_name, gain_name in fk_mod.GAIN_FIELDS.items():
        if cfg_name == "energy_metric":
            assert g.energy_pulled_back is False
        else:
            assert getattr(g, gain_name) == getattr(cfg, cfg_name), cfg_name
    assert fk_mod.fabric_gains(FabricConfig()).energy_pulled_back is True


def test_accumulate_adds_the_pulled_back_leaf():
    rng = np.random.default_rng(4)
    g = fk_mod.fabric_gains(FabricConfig())
    jac = rng.normal(size=(2, 7))
    mm, rhs = _empty_lhs(g)
    lv_mod.accumulate(mm, rhs, jac, 1, 0.7, 2.0, -0.3, 0.25)
    lv_mod.accumulate_diagonal(mm, rhs, 1, 3, 0.5, 0.125)
    ref_m = g.base_inertia * np.eye(7) + 0.7 * np.outer(jac[1], jac[1])
    ref_m[3, 3] += 0.5
    assert np.allclose(mm, ref_m, rtol=0, atol=1e-14)
    assert np.allclose(rhs[:, 0], jac[1] * 2.0 * -0.3, rtol=0, atol=1e-14)
    ref_f = jac[1] * 0.25
    ref_f[3] += 0.125
    assert np.allclose(rhs[:, 1], ref_f, rtol=0, atol=1e-14)


def test_waypoint_progress_passes_reached_waypoints_and_stops_at_the_last():
    pts = np.zeros((4, 3, 3))
    pts[1:] += np.array([1.0, 0.0, 0.0])  # waypoints 1..3 all 1 m away from the hand
    pts[3] += np.array([0.0, 1.0, 0.0])
    hp = np.zeros((3, 3))
    assert fk_mod._waypoint_progress(hp, pts, 0, 0.2, 0.08, 0.5) == (1, 0.0)  # reached 0, not 1
    assert fk_mod._waypoint_progress(hp, pts, 1, 0.2, 0.08, 0.5) == (1, 0.2)  # not reached, no timeout
    assert fk_mod._waypoint_progress(hp, pts, 1, 0.5, 0.08, 0.5) == (2, 0.0)  # timed out once
    assert fk_mod._waypoint_progress(pts[2], pts, 2, 0.0, 0.08, 0.5) == (3, 0.0)  # reached 2; 3 is the last
    assert fk_mod._waypoint_progress(pts[3], pts, 3, 9.0, 0.08, 0.5) == (3, 9.0)


def test_hand_attractor_force_is_the_gradient_of_its_potential():
    fc = FabricController(Obstacles())
    g = fc.gains
    q = Q0 + np.array([0.2, -0.1, 0.1, 0.2, -0.2, 0.1, 0.3])
    _, target, _ = _hand(fc, Q0 + 0.15)
    _, hp, jh = _hand(fc, q)
    mm, rhs = _empty_lhs(g)
    lv_mod.hand_attractors(mm, rhs, hp, jh, np.zeros((9, 7)), target, np.full(7, 0.1), 0, g)
    gains = (g.attractor_gain, g.orientation_gain, g.orientation_gain)
    a = g.attractor_sharpness

    def psi(qq):
        p = _hand(fc, qq)[1]
        r = np.linalg.norm(p - target, axis=1)
        return sum(k / a * np.log(np.cosh(a * rk)) for k, rk in zip(gains, r))

    assert np.allclose(rhs[:, 1], _num_grad(psi, q), rtol=1e-5, atol=1e-6)
    assert np.all(rhs[:, 0] == 0.0)  # no J̇q̇ at step 0
    w = np.linalg.eigvalsh(mm)
    assert w.min() >= g.base_inertia * (1 - 1e-9) and w.max() > 10 * g.base_inertia


def test_posture_leaf_is_a_potential_gradient_or_acts_in_the_hand_null_space():
    fc = FabricController(Obstacles())
    q = Q0 + 0.2
    posture = Q0.copy()
    _, _, jh = _hand(fc, q)
    g = fc.gains._replace(posture_nullspace=False)
    mm, rhs = _empty_lhs(g)
    acc = np.zeros(7)
    lv_mod.posture_leaf(mm, rhs, acc, q, posture, jh, g)
    k, a = g.posture_gain, g.posture_sharpness
    grad = _num_grad(lambda qq: k / a * np.log(np.cosh(a * np.linalg.norm(qq - posture))), q)
    assert np.allclose(rhs[:, 1], grad, rtol=1e-6, atol=1e-7) and np.all(acc == 0.0)
    assert np.allclose(np.diag(mm), g.base_inertia + g.posture_metric)
    g = fc.gains._replace(posture_nullspace=True)
    mm, rhs = _empty_lhs(g)
    lv_mod.posture_leaf(mm, rhs, acc, q, posture, jh, g)
    assert np.all(rhs == 0.0) and np.linalg.norm(acc) > 0.1 * np.linalg.norm(grad)
    assert np.linalg.norm(jh @ acc) < 1e-2 * np.linalg.norm(jh @ grad)  # the projection keeps the hand (λ > 0)


def _box_ahead_of_hand(gap):
    """A 10 cm box `gap` beyond the hand along its approach axis; the velocity toward it."""
    frames = _frames(Q0)
    t = frames[chain_arrays().eef]
    center = t[:3, 3] + t[:3, 2] * (gap + 0.05)
    obs = pack_obstacles(Obstacles(cuboid_centers=center[None], cuboid_dims=np.full((1, 3), 0.1),
                                   cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]])))
    jac = np.empty((3, 7))
    point_jacobian_into(frames, 7, t[:3, 3].copy(), jac)
    return frames, obs, np.linalg.pinv(jac) @ (0.3 * t[:3, 2])


def _obstacle_call(frames, obs, qd, g):
    sph = fk_mod.load_robot_spheres()
    mm, rhs = _empty_lhs(g)
    n = sph.frame.shape[0] * obs.count
    have = np.zeros((sph.frame.shape[0], obs.count), dtype=np.bool_)
    clear, hit = lv_mod.obstacle_barriers(mm, rhs, frames, qd, sph, obs, np.zeros((n, 7)), have, 1e9, g)
    return mm, rhs, clear, hit, have


def test_obstacle_barrier_pushes_back_only_while_approaching():
    g = fk_mod.fabric_gains(FabricConfig())
    frames, obs, toward = _box_ahead_of_hand(0.03)
    mm, rhs, clear, hit, have = _obstacle_call(frames, obs, toward, g)
    assert 0.0 < clear < g.barrier_cutoff and not hit and have.any()
    assert toward @ rhs[:, 0] > 0.0  # the geometry −M⁻¹f decelerates the approach
    assert np.linalg.eigvalsh(mm).max() > 2 * g.base_inertia
    mm, rhs, clear_away, _, _ = _obstacle_call(frames, obs, -toward, g)
    assert clear_away == clear and np.all(rhs == 0.0) and np.array_equal(mm, g.base_inertia * np.eye(7))
    _, _, _, hit, _ = _obstacle_call(frames, obs, toward, g._replace(collision_abort=-1.0))
    assert hit  # a clearance below −collision_abort counts as a collision
    frames, obs, toward = _box_ahead_of_hand(0.5)
    mm, rhs, clear, _, have = _obstacle_call(frames, obs, toward, g)
    assert clear == 1e9 and not have.any() and np.all(rhs == 0.0)  # beyond the cut-off: culled


def test_self_barrier_pushes_two_spheres_apart_only_while_approaching():
    g = fk_mod.fabric_gains(FabricConfig())
    q = Q0 + 0.1
    frames = _frames(q)
    ch = chain_arrays()
    pa, pb = frames[ch.eef, :3, 3], frames[2, :3, 3]
    dist = np.linalg.norm(pa - pb)
    r = (dist - 0.02) / 2  # x = 2 cm < self_barrier_cutoff
    sph = fk_mod.RobotSpheres(np.array([ch.eef, 2]), np.array([7, 1]), np.zeros((2, 3)), np.array([r, r]))
    ja, jb = np.empty((3, 7)), np.empty((3, 7))
    point_jacobian_into(frames, 7, pa.copy(), ja)
    point_jacobian_into(frames, 1, pb.copy(), jb)
    jx = (pa - pb) @ (ja - jb) / dist

    def call(qd):
        mm, rhs = _empty_lhs(g)
        lv_mod.self_barriers(mm, rhs, frames, qd, sph, np.array([0]), np.array([1]), np.empty((2, 3)),
                              np.empty((2, 3, 7)), np.full(2, -1), 0, g)
        return mm, rhs

    mm, rhs = call(-jx)  # ẋ = −|J|² < 0
    assert (-jx) @ rhs[:, 0] > 0.0 and np.allclose(rhs[:, 0] / np.linalg.norm(rhs[:, 0]), -jx / np.linalg.norm(jx))
    assert np.linalg.eigvalsh(mm).max() > 2 * g.base_inertia
    mm, rhs = call(jx)
    assert np.all(rhs == 0.0) and np.array_equal(mm, g.base_inertia * np.eye(7))


def test_limit_barrier_acts_on_the_approached_limit_only():
    g = fk_mod.fabric_gains(FabricConfig())
    lo = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 0])
    hi = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 1])
    q = (lo + hi) / 2
    q[1] = lo[1] + g.limit_margin + 0.05
    q[4] = hi[4] - g.limit_margin - 0.05
    for sign in (1.0, -1.0):
        qd = np.zeros(7)
        qd[1], qd[4] = -0.5 * sign, 0.5 * sign  # sign 1: toward both limits
        mm, rhs = _empty_lhs(g)
        lv_mod.limit_barriers(mm, rhs, q, qd, lo, hi, g)
        others = [0, 2, 3, 5, 6]
        assert np.all(rhs[others] == 0.0) and np.all(rhs[:, 1] == 0.0)
        if sign > 0:
            assert rhs[1, 0] < 0.0 < rhs[4, 0] and mm[1, 1] > g.base_inertia and mm[4, 4] > g.base_inertia
        else:
            assert np.all(rhs == 0.0) and np.array_equal(mm, g.base_inertia * np.eye(7))


def test_integrate_is_one_explicit_euler_step_and_flags_non_finite():
    rng = np.random.default_rng(2)
    q, qd, sol, post = rng.normal(size=7), rng.normal(size=7), rng.normal(size=(7, 2)), rng.normal(size=7)
    q1, qd1 = q.copy(), qd.copy()
    assert fk_mod._integrate(q1, qd1, sol, 0.3, 2.0, post, 0.005)
    assert np.allclose(q1, q + 0.005 * qd)
    assert np.allclose(qd1, qd + 0.005 * (-sol[:, 0] + 0.3 * qd - sol[:, 1] - 2.0 * qd - post))
    sol[2, 0] = np.nan
    assert not fk_mod._integrate(q1, qd1, sol, 0.3, 2.0, post, 0.005)


def test_euclidean_energy_rate_removes_the_geometry_along_the_velocity():
    rng = np.random.default_rng(6)
    g = fk_mod.fabric_gains(FabricConfig(energy_metric="euclidean"))
    qd, sol = rng.normal(size=7), rng.normal(size=(7, 2))
    mm = np.eye(7)
    alpha = fk_mod._energy_rate(mm, np.zeros((7, 7)), sol, qd, 3, g)
    assert alpha == pytest.approx(qd @ sol[:, 0] / (qd @ qd))
    g = fk_mod.fabric_gains(FabricConfig())
    prev = np.zeros((7, 7))
    alpha = fk_mod._energy_rate(mm, prev, sol, qd, 0, g)  # step 0: no Ṁ term
    assert alpha == pytest.approx(np.clip(qd @ sol[:, 0] / (qd @ qd), -0.5 / g.dt, 0.5 / g.dt))
    assert np.array_equal(prev, mm)
