"""Analytic IK of the Panda (robot.ik): round trips through FK, verification, limits, bad input,
collision-free IK with a real geometric checker."""

from __future__ import annotations

import numpy as np
import pytest

from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.ik import (
    BRANCHES,
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    collision_free_ik,
    collision_free_ik_many,
    collision_free_ik_solutions,
    ik,
    ik_batch,
)
from robot.ik_refine import newton_refine, rotation_log
from robot.kinematics import eef_jacobian, eef_pose, fk
from robot.transforms import make_pose, quat_to_matrix, rotation_angle, rot_z

LO, HI = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]


def _random_configs(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(LO, HI, size=(n, 7))


def _assert_solutions_reach(sols: np.ndarray, poses: np.ndarray) -> None:
    """Independent check: FK(sols) == poses within tolerance and sols within the real limits."""
    got = eef_pose(sols)
    dp = np.linalg.norm(got[:, :3, 3] - poses[:, :3, 3], axis=-1)
    # rotation error via the Frobenius chord (exact near zero): angle = 2 asin(|ΔR|_F / (2√2)).
    chord = np.linalg.norm(got[:, :3, :3] - poses[:, :3, :3], axis=(-2, -1))
    dr = 2 * np.arcsin(np.minimum(chord / (2 * np.sqrt(2)), 1.0))
    assert dp.max(initial=0) <= POSITION_TOLERANCE, dp.max()
    assert dr.max(initial=0) <= ROTATION_TOLERANCE, dr.max()
    assert np.all(sols >= LO) and np.all(sols <= HI)


def test_round_trip_10000_random_configurations():
    rng = np.random.default_rng(20240601)
    q = _random_configs(rng, 10_000)
    poses = eef_pose(q)
    sols, valid = ik_batch(poses, q[:, 6:7])
    assert sols.shape == (10_000, 1, BRANCHES, 7) and valid.shape == (10_000, 1, BRANCHES)
    reached = valid.any(axis=(1, 2))
    fail = 1.0 - reached.mean()
    dist = np.where(valid[:, 0], np.abs(np.nan_to_num(sols[:, 0]) - q[:, None]).max(-1), np.inf).min(-1)
    original = dist < 1e-6
    print(f"\nIK(FK(q)) misses: {fail:.4%} of poses; original q not among solutions: {1 - original.mean():.4%}")
    if (~original).any():
        miss = q[~original]
        # Seen so far: q5 ≈ ±π/2, where the two q6 roots merge; a solution within ~1e-5 rad is returned.
        print("  configs whose own q was not returned (distance to nearest solution, |sin q2|, q4, q5, q6):")
        print(np.c_[dist[~original][:5], np.abs(np.sin(miss[:5, 1])), miss[:5, 3:6]])
    assert reached.mean() >= 0.99
    assert original.mean() >= 0.98
    # Every returned solution reproduces its pose and is within limits.
    pi = np.nonzero(valid)[0]
    _assert_solutions_reach(sols[valid], poses[pi])
    # Invalid slots are NaN, valid ones finite.
    assert np.all(np.isnan(sols[~valid])) and np.all(np.isfinite(sols[valid]))


def test_several_q7_values_and_branches():
    pose = eef_pose(NEUTRAL_CONFIG)
    q7 = np.linspace(LO[6], HI[6], 9)
    sols = ik(pose, q7)
    assert sols.ndim == 2 and sols.shape[1] == 7 and sols.shape[0] >= 5
    _assert_solutions_reach(sols, np.broadcast_to(pose, (len(sols), 4, 4)))
    # each returned q7 is one of the requested ones (refinement moves it by far less than 1e-3)
    assert np.all(np.abs(sols[:, 6, None] - q7[None]).min(-1) < 1e-3)
    # the neutral configuration is among the solutions for its own q7
    own = ik(pose, NEUTRAL_CONFIG[6])
    assert np.abs(own - NEUTRAL_CONFIG).max(-1).min() < 1e-9
    # distinct branches for one q7 are distinct configurations
    d = np.abs(own[:, None] - own[None]).max(-1) + np.eye(len(own))
    assert d.min() > 1e-9


def test_every_in_limit_branch_is_returned():
    """Completeness oracle: damped Newton (q7 held fixed) from random starts finds in-limit
    solutions of the same pose; each of them must be among ik_batch's branches."""
    rng = np.random.default_rng(9)
    n, starts = 120, 20
    q = _random_configs(rng, n)
    poses = eef_pose(q)
    sols, valid = ik_batch(poses, q[:, 6:7])
    x = _random_configs(rng, n * starts)
    x[:, 6] = np.repeat(q[:, 6], starts)
    target = np.repeat(poses, starts, axis=0)
    for _ in range(60):
        cur = eef_pose(x)
        err = np.concatenate([target[:, :3, 3] - cur[:, :3, 3], rotation_log(target[:, :3, :3] @ np.swapaxes(cur[:, :3, :3], -1, -2))], -1)
        jac = eef_jacobian(x)[:, :, :6]
        step = np.einsum("bji,bj->bi", jac, np.linalg.solve(jac @ np.swapaxes(jac, -1, -2) + 1e-4 * np.eye(6), err[..., None])[..., 0])
        x[:, :6] += step * np.minimum(1.0, 0.5 / np.maximum(np.linalg.norm(step, axis=-1, keepdims=True), 1e-12))
    x = LO + np.mod(x - LO, 2 * np.pi)
    cur = eef_pose(x)
    err = np.linalg.norm(target[:, :3, 3] - cur[:, :3, 3], axis=-1) + rotation_angle(target[:, :3, :3], cur[:, :3, :3])
    found = (err < 1e-9) & np.all((x >= LO) & (x <= HI), axis=-1)
    assert found.mean() > 0.2  # the oracle found something to compare against
    owner = np.repeat(np.arange(n), starts)
    dist = np.nan_to_num(np.abs(sols[owner, 0] - x[:, None]).max(-1), nan=np.inf).min(-1)
    assert np.all(dist[found] < 1e-6), np.sort(dist[found])[-5:]


def _numpy_branches(poses: np.ndarray, q7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """robot.ik_closed_form's numpy derivation with robot.ik_refine's FK check: the reference the
    numba kernel (robot._ik_kernels) must reproduce -> sols (N, 8, 7), state (N, 8)."""
    from robot._ik_kernels import STATE_NEAR, STATE_VERIFIED
    from robot.ik import _REFINE_POSITION, _REFINE_ROTATION, POSITION_TOLERANCE, ROTATION_TOLERANCE
    from robot.ik_closed_form import closed_form, within_limits, wrap_into_limits
    from robot.ik_refine import pose_error

    sols = wrap_into_limits(closed_form(poses, q7)).reshape(-1, 7)
    state = np.zeros(len(sols), np.int8)
    idx = np.flatnonzero(within_limits(sols))
    dp, dr = pose_error(sols[idx], poses[idx // 8])
    good = (dp <= POSITION_TOLERANCE) & (dr <= ROTATION_TOLERANCE)
    near = ~good & (dp < _REFINE_POSITION) & (dr < _REFINE_ROTATION)
    state[idx[good]], state[idx[near]] = STATE_VERIFIED, STATE_NEAR
    return sols.reshape(-1, 8, 7), state.reshape(-1, 8)


def test_kernel_reproduces_the_numpy_derivation():
    """robot._ik_kernels.ik_branches against the numpy steps of robot.ik_closed_form and the FK check:
    the same roots (NaN pattern), the same angles to 1e-9 rad (rounding, amplified near the
    singularities), the same verdicts; on reachable, out-of-reach, shoulder-singular (q2 = 0) and
    wrist-limit poses."""
    from robot.ik import _branches

    rng = np.random.default_rng(21)
    q = _random_configs(rng, 4000)
    q[:300, 1] = 0.0
    q[300:600, 5] = REAL_JOINT_LIMITS[5, 0]
    poses = eef_pose(q)
    poses[600:1400, :3, 3] *= 1.7  # out of reach
    q7 = np.where(rng.random(len(q)) < 0.5, q[:, 6], rng.uniform(LO[6], HI[6], len(q)))
    ref, ref_state = _numpy_branches(poses, q7)
    got, state = _branches(poses, q7)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    finite = np.isfinite(ref)
    assert np.abs(got[finite] - ref[finite]).max() < 1e-9
    assert np.array_equal(state, ref_state)
    assert set(np.unique(state)) >= {0, 1}  # both verdicts occur


def test_duplicate_branches_are_reported_once():
    """robot._ik_kernels.drop_duplicates: a valid branch within 1e-9 rad of an earlier valid one is
    dropped (judged on the validity before any drop, so a chain of three keeps only the first);
    invalid branches neither drop nor are dropped; rows are independent."""
    from robot._ik_kernels import drop_duplicates

    rng = np.random.default_rng(5)
    sols = rng.uniform(-2, 2, (200, 8, 7))
    valid = rng.random((200, 8)) < 0.8
    sols[:50, 3] = sols[:50, 1] + 1e-10
    sols[:50, 5] = sols[:50, 3] + 1e-10  # 2e-10 from branch 1, 1e-10 from branch 3
    sols[50:100, 6] = sols[50:100, 2] + 1e-8  # not a duplicate
    valid[:50, [1, 3, 5]] = True
    valid[100:150, 0] = False
    sols[100:150, 4] = sols[100:150, 0]  # equal to an invalid branch: kept
    valid[100:150, 4] = True
    want = valid.copy()
    for r in range(len(sols)):
        for i in range(8):
            want[r, i] &= not any(valid[r, j] and np.abs(sols[r, i] - sols[r, j]).max() < 1e-9 for j in range(i))
    got = valid.copy()
    drop_duplicates(sols, got, 1e-9)
    assert np.array_equal(got, want)
    assert not got[:50, [3, 5]].any() and got[:50, 1].all()
    assert np.array_equal(got[50:100, 6], valid[50:100, 6]) and got[100:150, 4].all()


@pytest.mark.parametrize(
    "joint, value",
    [(1, 0.0), (1, 1e-8), (3, REAL_JOINT_LIMITS[3, 1]), (3, REAL_JOINT_LIMITS[3, 0]), (5, REAL_JOINT_LIMITS[5, 0]), (5, np.pi)],
)
def test_singular_and_limit_configurations(joint, value):
    """Shoulder singularity (q2 = 0), elbow and wrist at their limits: the pose is still reached."""
    rng = np.random.default_rng(joint)
    q = _random_configs(rng, 500)
    q[:, joint] = value
    poses = eef_pose(q)
    sols, valid = ik_batch(poses, q[:, 6:7])
    reached = valid.any(axis=(1, 2))
    assert reached.mean() >= 0.99, reached.mean()
    _assert_solutions_reach(sols[valid], poses[np.nonzero(valid)[0]])


def test_random_workspace_poses_only_verified_solutions():
    """Poses not made by FK (uniform positions, uniform rotations), 16 q7 values each."""
    rng = np.random.default_rng(4)
    n = 500
    quat = rng.normal(size=(n, 4))
    poses = make_pose(quat_to_matrix(quat), rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.1], size=(n, 3)))
    q7 = rng.uniform(LO[6], HI[6], size=(n, 16))
    sols, valid = ik_batch(poses, q7)
    assert valid.any(axis=(1, 2)).mean() > 0.3  # a good share of this box is reachable
    _assert_solutions_reach(sols[valid], poses[np.nonzero(valid)[0]])
    # the closed form keeps q7; only Newton-refined branches may move it, and by very little
    assert np.abs(sols[valid][:, 6] - np.broadcast_to(q7[..., None], valid.shape)[valid]).max() < 1e-3


def test_unreachable_pose_gives_no_solution():
    far = make_pose(np.eye(3), np.array([2.0, 0.0, 0.5]))
    assert ik(far, np.linspace(-2.0, 2.0, 5)).shape == (0, 7)
    sols, valid = ik_batch(far[None], np.zeros((1, 3)))
    assert not valid.any() and np.all(np.isnan(sols))


def test_newton_refinement_converges_from_a_perturbed_branch():
    rng = np.random.default_rng(3)
    q = _random_configs(rng, 200)
    q[:, 1] = np.clip(q[:, 1], -1.5, 1.5)
    poses = eef_pose(q)
    start = q + rng.normal(scale=1e-3, size=q.shape)
    refined = newton_refine(start, poses)
    got = eef_pose(refined)
    dp = np.linalg.norm(got[:, :3, 3] - poses[:, :3, 3], axis=-1)
    dr = rotation_angle(got[:, :3, :3], poses[:, :3, :3])
    assert np.mean((dp < 1e-9) & (dr < 1e-7)) > 0.97


@pytest.mark.parametrize(
    "pose, message",
    [
        (np.eye(3), "shape"),
        (np.full((4, 4), np.nan), "NaN"),
        (make_pose(np.diag([1.0, 1.0, -1.0]), np.zeros(3)), "not a rotation"),
        (make_pose(2.0 * np.eye(3), np.zeros(3)), "not a rotation"),
        (np.ones((4, 4)), "bottom row"),
    ],
)
def test_bad_pose_raises(pose, message):
    with pytest.raises(ValueError, match=message):
        ik(pose, 0.0)
    with pytest.raises(ValueError, match=message if message != "shape" else "shape"):
        ik_batch(np.asarray(pose)[None], np.zeros((1, 1)))


def test_bad_q7_raises():
    pose = eef_pose(NEUTRAL_CONFIG)
    with pytest.raises(ValueError, match="NaN"):
        ik(pose, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="limits"):
        ik(pose, 3.5)
    with pytest.raises(ValueError, match=r"\(P, K\)"):
        ik_batch(pose[None], np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        ik_batch(np.stack([pose, pose]), np.zeros((3, 1)))


class HalfSpaceChecker:
    """A real geometric predicate: in collision when any frame origin of panda_link2 .. right_gripper
    lies in the half-space normal · x > offset (a floor: normal −z; a ceiling: normal +z). The base
    links, which stand on the floor, are ignored."""

    def __init__(self, normal, offset: float):
        self.normal = np.asarray(normal, dtype=np.float64)
        self.offset = offset
        self.calls = 0

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        self.calls += 1
        origins = fk(np.asarray(q))[:, 2:, :3, 3]
        return np.any(origins @ self.normal > self.offset, axis=-1)


def _ceiling(height: float = 0.6) -> HalfSpaceChecker:
    return HalfSpaceChecker([0.0, 0.0, 1.0], height)


def _floor(height: float) -> HalfSpaceChecker:
    return HalfSpaceChecker([0.0, 0.0, -1.0], -height)


def _low_pose() -> np.ndarray:
    """A downward-pointing grasp 12 cm above the floor; elbow-up branches rise above 0.6 m."""
    rot = np.diag([1.0, -1.0, -1.0]) @ rot_z(0.3)
    return make_pose(rot, np.array([0.45, 0.15, 0.12]))


def test_collision_free_ik_returns_a_free_verified_config():
    pose = _low_pose()
    checker = _ceiling()
    all_sols = ik(pose, np.linspace(LO[6], HI[6], 41))
    hits = checker.in_collision(all_sols)
    assert hits.any() and (~hits).any(), "the scene must make the choice non-trivial"
    q = collision_free_ik(None, pose, np.random.default_rng(7), retries=200, checker=checker)
    assert q is not None and q.shape == (7,)
    assert not checker.in_collision(q[None])[0]
    _assert_solutions_reach(q[None], pose[None])
    # deterministic given the rng state
    again = collision_free_ik(None, pose, np.random.default_rng(7), retries=200, checker=_ceiling())
    np.testing.assert_array_equal(q, again)


def test_collision_free_ik_none_when_everything_collides():
    pose = _low_pose()
    checker = _floor(0.2)  # the gripper (at 0.12 m) is always below it
    assert collision_free_ik(None, pose, np.random.default_rng(0), retries=100, checker=checker, batch=32) is None
    assert checker.calls >= 3  # it did check solutions in (almost) every round: the pose is reachable


def test_collision_free_ik_many_solves_each_pose():
    rng = np.random.default_rng(11)
    q = _random_configs(rng, 12)
    poses = eef_pose(q)
    checker = _floor(0.0)
    configs, found = collision_free_ik_many(None, poses, np.random.default_rng(5), retries=256, checker=checker)
    free_pose = ~checker.in_collision(q)  # the original config proves those poses have a free solution
    assert found[free_pose].mean() >= 0.9
    assert np.all(np.isnan(configs[~found]))
    _assert_solutions_reach(configs[found], poses[found])
    assert not checker.in_collision(configs[found]).any()


def test_collision_free_ik_bad_arguments():
    pose = _low_pose()
    with pytest.raises(ValueError, match="retries"):
        collision_free_ik(None, pose, np.random.default_rng(0), retries=0, checker=_floor(0.0))
    with pytest.raises(ValueError, match="rng"):
        collision_free_ik(None, pose, 0, checker=_floor(0.0))
    with pytest.raises(ValueError, match="shape"):
        collision_free_ik(None, np.eye(3), np.random.default_rng(0), checker=_floor(0.0))


def test_collision_free_ik_with_the_default_collision_ensemble():
    """checker=None builds robot.collision.ensemble.CollisionEnsemble(obstacles) (env or self collision)."""
    ensemble = pytest.importorskip("robot.collision.ensemble")
    from robot.primitives import Cuboid, Obstacles

    table = Cuboid(center=np.array([0.6, 0.0, 0.1]), dims=np.array([0.4, 1.0, 0.2]), quat=np.array([1.0, 0, 0, 0]))
    obstacles = Obstacles.from_primitives([table])
    rot = np.diag([1.0, -1.0, -1.0]) @ rot_z(0.4)
    pose = make_pose(rot, np.array([0.55, 0.05, 0.36]))  # 16 cm above the table top, pointing down
    q = collision_free_ik(obstacles, pose, np.random.default_rng(2), retries=200)
    assert q is not None
    _assert_solutions_reach(q[None], pose[None])
    checker = ensemble.CollisionEnsemble(obstacles)
    assert not (np.asarray(checker.env_collision(q[None])) | np.asarray(checker.self_collision(q[None])))[0]


def test_collision_free_ik_solutions_gives_distinct_free_goal_set():
    pose = _low_pose()
    checker = _ceiling()
    sols = collision_free_ik_solutions(None, pose, np.random.default_rng(1), count=6, retries=300, checker=checker)
    assert sols.shape == (6, 7)
    assert not checker.in_collision(sols).any()
    _assert_solutions_reach(sols, np.broadcast_to(pose, (6, 4, 4)))
    gaps = np.abs(sols[:, None] - sols[None]).max(-1) + np.eye(6)
    assert gaps.min() >= 1e-3
    again = collision_free_ik_solutions(None, pose, np.random.default_rng(1), count=6, retries=300, checker=_ceiling())
    np.testing.assert_array_equal(sols, again)
    none = collision_free_ik_solutions(None, pose, np.random.default_rng(1), count=3, retries=50, checker=_floor(0.2))
    assert none.shape == (0, 7)
    with pytest.raises(ValueError, match="count"):
        collision_free_ik_solutions(None, pose, np.random.default_rng(1), count=0, checker=checker)


def test_collision_free_ik_with_the_sphere_checker_under_a_shelf():
    """A real collision checker (robot.collision.spheres): a table and a shelf board 70 cm up, so
    the elbow-up branches hit the shelf and collision_free_ik has to pick among the branches."""
    spheres = pytest.importorskip("robot.collision.spheres")
    from robot.primitives import Cuboid, Obstacles

    unit = np.array([1.0, 0.0, 0.0, 0.0])
    table = Cuboid(center=np.array([0.6, 0.0, 0.1]), dims=np.array([0.4, 1.0, 0.2]), quat=unit)
    shelf = Cuboid(center=np.array([0.45, 0.0, 0.725]), dims=np.array([0.5, 1.2, 0.05]), quat=unit)
    obstacles = Obstacles.from_primitives([table, shelf])
    checker = spheres.SphereChecker(obstacles)
    pose = make_pose(np.diag([1.0, -1.0, -1.0]) @ rot_z(0.4), np.array([0.55, 0.05, 0.36]))
    hits = checker.in_collision(ik(pose, np.linspace(LO[6], HI[6], 41)))
    assert hits.any() and (~hits).any()
    q = collision_free_ik(obstacles, pose, np.random.default_rng(2), retries=200, checker=checker)
    assert q is not None and not checker.in_collision(q[None])[0]
    _assert_solutions_reach(q[None], pose[None])


def test_posture_ik_is_the_free_solution_nearest_the_reference():
    """Oracle: every solution of ik() over the same sweep, the free ones, the nearest in the metric."""
    from robot.ik import POSTURE_WEIGHTS, posture_ik_many, q7_sweep

    rng = np.random.default_rng(3)
    q = np.clip(NEUTRAL_CONFIG + rng.uniform(-0.6, 0.6, (8, 7)), LO, HI)
    poses = eef_pose(q)
    checker = _ceiling(0.55)
    configs, found = posture_ik_many(None, poses, NEUTRAL_CONFIG, checker=checker, q7_samples=32)
    for k in range(len(poses)):
        sols = ik(poses[k], q7_sweep(32, NEUTRAL_CONFIG[6]))
        free = sols[~checker.in_collision(sols)] if len(sols) else sols
        assert found[k] == (len(free) > 0)
        if found[k]:
            d = np.sqrt((POSTURE_WEIGHTS * (free - NEUTRAL_CONFIG) ** 2).sum(axis=1))
            np.testing.assert_allclose(configs[k], free[np.argmin(d)], atol=1e-9)
    _assert_solutions_reach(configs[found], poses[found])
    # deterministic: no rng involved
    again, _ = posture_ik_many(None, poses, NEUTRAL_CONFIG, checker=_ceiling(0.55), q7_samples=32)
    np.testing.assert_array_equal(np.nan_to_num(configs), np.nan_to_num(again))


def test_posture_ik_puts_near_poses_on_near_configurations():
    """Hand poses 20° apart get configurations < 1 rad apart by the posture rule; the random rule
    (random q7, random branch order) typically puts them on different branches."""
    from robot.ik import posture_ik_many

    base = eef_pose(NEUTRAL_CONFIG[None])[0]
    base[:3, 3] += [0.15, 0.1, -0.1]
    turned = base.copy()
    turned[:3, :3] = rot_z(np.radians(20.0)) @ base[:3, :3]
    poses = np.stack([base, turned])
    free = _floor(-1.0)  # nothing collides
    configs, found = posture_ik_many(None, poses, NEUTRAL_CONFIG, checker=free)
    assert found.all()
    assert np.abs(configs[0] - configs[1]).max() < 1.0
    gaps = []
    for seed in range(20):
        rnd, ok = collision_free_ik_many(None, poses, np.random.default_rng(seed), retries=64, checker=free)
        gaps.append(np.abs(rnd[0] - rnd[1]).max())
    assert np.median(gaps) > 1.0
