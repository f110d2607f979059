"""The Hybrid expert's speed paths give the answers of the plain ones: the fused single-state
gripper check, the per-scene pybullet distance memo, the per-pair memo of rollouts / smoothings /
verifications, and the partial ("decisive") verification of outcomes that cannot be reported."""

from __future__ import annotations

import numpy as np

from experts import result as rc
from experts.hybrid.config import SE3PlannerConfig
from experts.hybrid.expert import HybridExpert, _seed_ompl
from experts.hybrid.gripper import GripperChecker
from experts.hybrid.se3_planner import plan_se3
from experts.smoothing import interpolate_path
from experts.verify import verify_report
from robot.collision.pybullet_checker import PybulletChecker
from robot.primitives import Cuboid, Obstacles
from robot.transforms import make_pose, quat_to_matrix

from tests.experts.test_hybrid import Q_A, Q_B, _pair, _wall_scene


def _random_states(rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    xyz = rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.7], size=(n, 3))
    quat = rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, size=(n, 1))  # not normalised: the check normalises
    return xyz, quat


def test_state_collision_is_gripper_collision_bit_for_bit():
    start, goal, obstacles = _wall_scene()
    rng = np.random.default_rng(3)
    xyz, quat = _random_states(rng, 600)
    for checker in (GripperChecker(obstacles), GripperChecker(obstacles, margin=0.03),
                    GripperChecker(obstacles, margin=0.03, taper_points=np.stack([start[:3, 3], goal[:3, 3]]),
                                   taper_radius=0.2)):
        plain = np.array([checker.gripper_collision(make_pose(quat_to_matrix(q), p)[None])[0] for p, q in zip(xyz, quat)])
        fused = np.array([checker.state_collision(*p, *q) for p, q in zip(xyz, quat)])
        assert 60 < plain.sum() < 540  # both outcomes occur
        assert np.array_equal(plain, fused)


def test_plan_se3_with_the_fused_state_check_plans_the_same_path():
    start, goal, obstacles = _wall_scene()
    checker = GripperChecker(obstacles, margin=0.01, taper_points=np.stack([start[:3, 3], goal[:3, 3]]))
    cfg = SE3PlannerConfig(max_iterations=1500, waypoints=60)
    _seed_ompl(11)
    plain = plan_se3(start, goal, checker.gripper_collision, cfg)
    _seed_ompl(11)
    fused = plan_se3(start, goal, checker.gripper_collision, cfg, state_collision_fn=checker.state_collision)
    assert plain is not None and np.array_equal(plain, fused)


def test_pybullet_distance_rows_are_remembered_per_scene():
    floor = Obstacles.from_primitives([Cuboid(center=np.array([0.5, 0.0, 0.2]), dims=np.array([0.3, 0.3, 0.3]))])
    qs = interpolate_path(np.stack([Q_A, Q_B]), 0.2)
    batch = np.concatenate([qs, qs[::-1], qs[:3]])  # repeats inside one call and across calls
    memo = PybulletChecker(floor)
    first = memo.link_distances(batch)
    again = memo.link_distances(batch)
    fresh = np.concatenate([PybulletChecker(floor).link_distances(q[None]) for q in batch])
    assert np.array_equal(first, fresh) and np.array_equal(again, fresh)
    assert np.array_equal(memo.self_pair_distances(batch), PybulletChecker(floor).self_pair_distances(batch))
    moved = Obstacles.from_primitives([Cuboid(center=np.array([0.5, 0.3, 0.2]), dims=np.array([0.3, 0.3, 0.3]))])
    memo.set_obstacles(moved)  # new obstacles: nothing remembered from the old ones
    assert np.array_equal(memo.link_distances(batch), PybulletChecker(moved).link_distances(batch))
    assert not np.array_equal(memo.link_distances(batch), fresh)


def _trajectories(problem) -> list[np.ndarray]:
    """50-step trajectories from the start: the straight joint motion to the goal, one ending off the
    target, one through the floor, one past a joint limit, one with a jerk."""
    line = np.linspace(Q_A, Q_B, 50)
    short = np.linspace(Q_A, Q_A + 0.5 * (Q_B - Q_A), 50)
    floor = line.copy()
    floor[20:30, 1] += 1.2
    floor[20:30, 3] += 0.6
    limit = line.copy()
    limit[25, 6] = 3.5
    jerk = line.copy()
    jerk[25] += 0.2
    return [line, short, floor, limit, jerk]


def test_decisive_codes_decide_as_verification_does():
    pair = _pair()
    problem = pair.problem("forward")
    expert = HybridExpert()
    expert.warmup()
    scene = expert._scene(problem.obstacles)
    c = expert.config
    seen = set()
    for traj in _trajectories(problem):
        for valid in (True, False):
            full = list(verify_report(traj, problem, config=c.verify, self_screen=scene.screen,
                                      ensemble_factory=lambda: scene.ensemble, symmetric_grasp=c.symmetric_grasp).codes)
            if not valid and rc.ENV_COLLISION not in full:
                full.append(rc.ENV_COLLISION)
            part, _ = expert._decisive_codes(scene, problem, traj, valid)
            assert set(part) <= set(full)
            assert (not part) == (not full)  # accepted exactly when verification accepts
            within = {rc.SELF_COLLISION, rc.ENV_COLLISION}
            assert (set(part) <= within) == (set(full) <= within)  # the same choice to refine
            seen.add(tuple(full))
    assert () in seen and len(seen) >= 4  # accepted and several failures were exercised


def test_solving_a_pair_again_gives_the_same_outcomes():
    pair = _pair()
    expert = HybridExpert()
    once = expert.solve_pair(pair, np.random.default_rng(5))
    twice = expert.solve_pair(pair, np.random.default_rng(5))  # same scene object: the memo starts empty
    fresh = HybridExpert().solve_pair(pair, np.random.default_rng(5))
    for a, b, f in zip(once, twice, fresh):
        assert a.accepted == b.accepted == f.accepted and a.error_codes == b.error_codes == f.error_codes
        assert np.array_equal(a.trajectory, b.trajectory) and np.array_equal(a.trajectory, f.trajectory)
        assert a.metrics == b.metrics or np.allclose(list(a.metrics.values()), list(b.metrics.values()), equal_nan=True)


def test_round5_rescue_and_refinement_switches_validate():
    from experts.exceptions import ExpertConfigError
    from experts.hybrid.config import HybridExpertConfig

    cfg = HybridExpertConfig()
    assert cfg.rescue_first_accepted is True and cfg.refine_invalid_smoothing is False
    for name in ("rescue_first_accepted", "refine_invalid_smoothing"):
        try:
            HybridExpertConfig(**{name: 1})
        except ExpertConfigError as exc:
            assert name in str(exc)
        else:  # pragma: no cover - the assertion below fails
            raise AssertionError(f"{name}=1 was accepted")


def _blocked_path():
    """A joint path from Q_A to Q_B with a box on the hand's way, and its problem."""
    from experts.smoothing import interpolate_path as dense
    from robot.kinematics import eef_pose

    path = dense(np.stack([Q_A, Q_B]), 0.01)
    mid = eef_pose(path[len(path) // 2])[:3, 3]
    box = Cuboid(center=mid, dims=np.array([0.08, 0.08, 0.08]))
    import dataclasses

    problem = dataclasses.replace(_pair().problem("forward"), obstacles=Obstacles.from_primitives([box]))
    return path, problem


def test_pass_one_leaves_a_curve_without_free_smoothing_to_the_rescue():
    import dataclasses

    from experts.hybrid.config import HybridExpertConfig
    from experts.hybrid.expert import StageTimings

    path, problem = _blocked_path()
    calls = {}
    for refine in (False, True):
        expert = HybridExpert(dataclasses.replace(HybridExpertConfig(), refine_invalid_smoothing=refine))
        expert.warmup()
        scene = expert._scene(problem.obstacles)
        timings = StageTimings()
        out = expert._smooth_and_verify("forward", problem, scene, path, 0.0, timings, np.inf)
        assert not out.accepted and "env_collision" in out.error_codes
        calls[refine] = len(timings.smoothing)
    assert calls[False] == 1 and calls[True] == 3  # 12, 24, 48 knots before


def test_capped_sphere_distance_rows_are_remembered():
    from robot.collision.spheres import SphereChecker

    _, _, obstacles = _wall_scene()
    qs = interpolate_path(np.stack([Q_A, Q_B]), 0.1)
    batch = np.concatenate([qs, qs[::2], qs[:1]])
    memo = SphereChecker(obstacles)
    first = memo.sphere_distances(batch, cap=0.1)
    again = memo.sphere_distances(batch[::-1], cap=0.1)[::-1]
    fresh = np.concatenate([SphereChecker(obstacles).sphere_distances(q[None], cap=0.1) for q in batch])
    assert np.array_equal(first, fresh) and np.array_equal(again, fresh)
    assert np.array_equal(memo.sphere_distances(batch, cap=0.05), SphereChecker(obstacles).sphere_distances(batch, cap=0.05))


def test_a_rollout_stuck_far_from_its_target_stops_early():
    import dataclasses

    from experts.hybrid.config import FabricConfig
    from experts.hybrid.fabric import CONVERGED, NOT_CONVERGED, FabricController
    from robot.kinematics import eef_pose

    wall = Obstacles.from_primitives([Cuboid(center=np.array([0.45, 0.0, 0.4]), dims=np.array([0.04, 1.2, 1.2]))])
    behind = eef_pose(Q_A).copy()
    behind[:3, 3] = [0.7, 0.0, 0.4]  # on the far side of the wall: the hand presses against it
    reach = eef_pose(Q_B)  # in reach in front of the wall
    on = FabricController(wall)
    off = FabricController(wall, dataclasses.replace(FabricConfig(), stuck_abort_s=0.0))
    start = eef_pose(Q_A)
    through = np.repeat(behind[None], 40, axis=0)  # waypoints straight through the wall
    through[:, :3, 3] = np.linspace(start[:3, 3], behind[:3, 3], 40)
    stuck_on, stuck_off = on.rollout(Q_A, through), off.rollout(Q_A, through)
    assert stuck_on.status == stuck_off.status == NOT_CONVERGED and stuck_off.position_error > 0.1
    assert stuck_on.steps < stuck_off.steps  # it stopped once it no longer got closer
    assert np.array_equal(stuck_on.path, stuck_off.path[: stuck_on.steps + 1])  # the same motion until then
    free_on, free_off = on.rollout(Q_A, reach[None]), off.rollout(Q_A, reach[None])
    assert free_on.status == CONVERGED and np.array_equal(free_on.path, free_off.path)  # a reaching one: unchanged


def test_a_rollout_that_follows_a_detour_away_from_its_target_is_not_stuck():
    """The plan leads the hand away from the target first (twice up 0.4 m and back, as out of a
    cubby), for longer than `stuck_abort_s`: it reaches waypoint after waypoint, so the stuck stop
    must not cut it; it converges on exactly the path it takes with the stop off."""
    import dataclasses

    from experts.hybrid.config import FabricConfig
    from experts.hybrid.fabric import CONVERGED, FabricController
    from robot.kinematics import eef_pose

    far = Obstacles.from_primitives([Cuboid(center=np.array([-0.6, 0.6, 0.1]), dims=np.array([0.05, 0.05, 0.05]))])
    start, goal = eef_pose(Q_A), eef_pose(Q_B)
    s, g = start[:3, 3], goal[:3, 3]
    top = s + np.array([0.0, 0.0, 0.4])
    out_and_back = [np.linspace(s, top, 40), np.linspace(top, s, 40)]
    points = np.concatenate(out_and_back * 2 + [np.linspace(s, g, 20)])
    waypoints = np.repeat(goal[None], len(points), axis=0)
    waypoints[:, :3, 3] = points
    waypoints[:160, :3, :3] = start[:3, :3]
    on = FabricController(far)
    off = FabricController(far, dataclasses.replace(FabricConfig(), stuck_abort_s=0.0))
    a, b = on.rollout(Q_A, waypoints), off.rollout(Q_A, waypoints)
    assert b.status == CONVERGED and b.steps * FabricConfig().dt > 1.5 * FabricConfig().stuck_abort_s
    assert a.status == CONVERGED and np.array_equal(a.path, b.path)
