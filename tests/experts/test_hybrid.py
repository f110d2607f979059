"""The Hybrid expert: SE(3) AIT* for the floating gripper, and full solves through verification."""

from __future__ import annotations

import numpy as np
import pytest

from experts.grasp import flip
from experts.hybrid.config import HybridExpertConfig, SE3PlannerConfig
from experts.hybrid.expert import HybridExpert
from experts.hybrid.gripper import GripperChecker
from experts.hybrid.se3_planner import plan_se3, slerp_poses
from experts.result import TRAJECTORY_STEPS
from experts.verify import verify
from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from robot.transforms import matrix_to_quat, pose7_to_matrix, rotation_angle
from scenes.problem import Candidate, ProblemPair

Q_A = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
Q_B = Q_A + np.array([1.0, 0, 0, 0, 0, 0, 0])


def _wall_scene():
    """Two gripper poses 0.5 m apart in y with a wall between them."""
    start = eef_pose(Q_A)
    start[:3, 3] = [0.5, -0.25, 0.35]
    goal = start.copy()
    goal[:3, 3] = [0.5, 0.25, 0.35]
    wall = Cuboid(center=np.array([0.5, 0.0, 0.3]), dims=np.array([0.3, 0.04, 0.6]))
    return start, goal, Obstacles.from_primitives([wall])


def _pair():
    """A neutral start and a target 1 rad of joint 1 away, a post beside the way and a floor."""
    pa, pb = eef_pose(Q_A), eef_pose(Q_B)
    mid = (pa[:3, 3] + pb[:3, 3]) / 2
    top = mid[2] - 0.05
    obstacles = Obstacles.from_primitives(
        [
            Cuboid(center=np.array([0.5, 0.0, -0.06]), dims=np.array([1.2, 1.6, 0.02])),
            Cuboid(center=np.array([mid[0] * 1.15, mid[1] * 1.15, top / 2]), dims=np.array([0.08, 0.08, top + 0.05])),
        ]
    )
    return ProblemPair(
        job_seed=0, scene_index=0, pair_index=0, scene_type="tabletop", problem_type="neutral",
        obstacles=obstacles,
        start=Candidate(config=Q_A, pose=pa, kind="neutral"),
        goal=Candidate(config=Q_B, pose=pb),
    )


def test_gripper_checker_matches_the_sphere_checker():
    _, _, obstacles = _wall_scene()
    rng = np.random.default_rng(0)
    poses = np.repeat(eef_pose(Q_A)[None], 400, axis=0)
    poses[:, :3, 3] = rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.7], size=(400, 3))
    mine = GripperChecker(obstacles)
    theirs = SphereChecker(obstacles).gripper_collision(poses)
    ours = mine.gripper_collision(poses)
    assert 50 < ours.sum() < 350  # both outcomes occur
    clear = np.abs(mine.clearance(poses)) > 1e-6
    assert np.array_equal(ours[clear], theirs[clear])


def test_se3_plan_goes_around_the_wall():
    start, goal, obstacles = _wall_scene()
    checker = GripperChecker(obstacles)
    straight = slerp_poses(start[:3, 3], matrix_to_quat(start[:3, :3]), goal[:3, 3], matrix_to_quat(goal[:3, :3]), np.linspace(0, 1, 50))
    assert checker.gripper_collision(straight).any()  # the problem is not trivial
    cfg = SE3PlannerConfig(budget_s=2.0, waypoints=120)
    wps = plan_se3(start, goal, checker.gripper_collision, cfg)
    assert wps is not None and wps.shape == (120, 4, 4)
    assert np.allclose(wps[0], start) and np.allclose(wps[-1], goal)
    # every pose, and the motion between successive poses, is collision-free
    dense = np.concatenate(
        [
            slerp_poses(a[:3, 3], matrix_to_quat(a[:3, :3]), b[:3, 3], matrix_to_quat(b[:3, :3]), np.linspace(0, 1, 5))
            for a, b in zip(wps[:-1], wps[1:])
        ]
    )
    assert not checker.gripper_collision(dense).any()
    assert not SphereChecker(obstacles).gripper_collision(dense).any()
    assert np.all(np.isclose(np.linalg.det(wps[:, :3, :3]), 1.0))


def test_se3_plan_is_none_when_the_goal_collides():
    start, goal, obstacles = _wall_scene()
    goal[:3, 3] = [0.5, 0.0, 0.35]  # inside the wall
    checker = GripperChecker(obstacles)
    assert plan_se3(start, goal, checker.gripper_collision, SE3PlannerConfig(budget_s=0.5)) is None


def test_registry_builds_the_hybrid_expert():
    from experts.registry import get_expert

    expert = get_expert("hybrid", {"time_limit_s": 5.0, "planner": {"budget_s": 0.5}})
    assert isinstance(expert, HybridExpert)
    assert expert.config.planner.budget_s == 0.5


def test_solve_pair_forward_and_backward_are_verified():
    pair = _pair()
    expert = HybridExpert(HybridExpertConfig(time_limit_s=30.0))  # cap far above the work: CI load cannot time it out
    forward, backward, timings = expert.solve_pair_with_timings(pair, np.random.default_rng(0))
    for outcome, direction in ((forward, "forward"), (backward, "backward")):
        problem = pair.problem(direction)
        assert outcome.direction == direction
        assert outcome.accepted, outcome.error_codes
        traj = outcome.trajectory
        assert traj.shape == (TRAJECTORY_STEPS, 7)
        assert np.allclose(traj[0], problem.start_config)
        # the fabric reached the *requested* target, and the full verification agrees
        final = eef_pose(traj[-1])
        assert np.linalg.norm(final[:3, 3] - problem.goal.pose[:3, 3]) <= 0.01
        # the requested target or its symmetric twin (experts.grasp), the one the outcome reports
        reached = pose7_to_matrix(outcome.target_pose)
        assert np.degrees(rotation_angle(final[:3, :3], reached[:3, :3])) <= 15.0
        assert np.allclose(reached, problem.goal.pose) or np.allclose(reached, flip(problem.goal.pose))
        assert verify(traj, problem, symmetric_grasp=True) == ()
        assert outcome.plan_time_s > 0 and outcome.total_time_s >= outcome.plan_time_s / 2
        assert np.isfinite(outcome.metrics["sparc_joint"])
    assert len(timings.rollout) == 2 and timings.plan > 0


def test_solve_one_problem_and_the_hard_limit():
    pair = _pair()
    problem = pair.problem("forward")
    out = HybridExpert().solve(problem, np.random.default_rng(1))
    assert out.accepted, out.error_codes
    # a limit that the planner cannot meet is recorded as a timeout, not raised
    tight = HybridExpert(HybridExpertConfig(time_limit_s=1e-4))
    late = tight.solve(problem, np.random.default_rng(1))
    assert not late.accepted and "timeout" in late.error_codes


def test_start_in_collision_is_recorded():
    pair = _pair()
    blocked = Obstacles.from_primitives([Cuboid(center=eef_pose(Q_A)[:3, 3], dims=np.array([0.1, 0.1, 0.1]))])
    bad = ProblemPair(
        job_seed=0, scene_index=0, pair_index=1, scene_type="tabletop", problem_type="neutral",
        obstacles=blocked, start=pair.start, goal=pair.goal,
    )
    forward, backward = HybridExpert().solve_pair(bad, np.random.default_rng(0))
    assert forward.error_codes == ("start_invalid",) and backward.error_codes == ("goal_invalid",)


def test_config_mappings_and_validation():
    from experts.exceptions import ExpertConfigError

    cfg = HybridExpertConfig(planner={"budget_s": 0.3}, fabric={"dt": 0.004})
    assert cfg.planner.budget_s == 0.3 and cfg.fabric.dt == 0.004
    assert cfg.with_budget(2.0).planner.budget_s == 2.0
    with pytest.raises(ExpertConfigError, match="time_limit_s"):
        HybridExpertConfig(time_limit_s=0)
    with pytest.raises(ExpertConfigError, match="planner"):
        HybridExpertConfig(planner={"no_such_field": 1})


def test_fallback_rollout_reaches_the_target_when_the_waypoints_mislead():
    """Waypoints through an unreachable pose make the first rollout miss; the target-only fallback
    (the fabric alone) reaches and verifies, and without fallbacks the miss is what is recorded."""
    from experts.hybrid.expert import StageTimings

    pair = _pair()
    problem = pair.problem("forward")
    far = eef_pose(Q_A)
    far[:3, 3] = [0.0, 0.0, 2.5]  # out of reach
    waypoints = np.stack([eef_pose(Q_A)] + [far] * 40 + [problem.goal.pose])
    deadline = __import__("time").perf_counter() + 30.0
    results = {}
    for fallbacks in (0, 3):
        # the rescue pass (mesh-certified smoothing, joint-space convergence) and replans off: the variants alone
        expert = HybridExpert(HybridExpertConfig(fallback_rollouts=fallbacks, smoothing_mesh_fallback=False,
                                                 convergence_candidates=0, replans=0))
        expert.warmup()
        timings = StageTimings()
        scene = expert._scene(problem.obstacles)
        results[fallbacks] = (expert._follow("forward", problem, scene, waypoints, 0.0, 0.0, deadline, timings), timings)
    plain, plain_t = results[0]
    assert not plain.accepted and "miss_position" in plain.error_codes and len(plain_t.rollout) == 1
    rescued, rescued_t = results[3]
    assert rescued.accepted, rescued.error_codes
    assert len(rescued_t.rollout) >= 2
    assert verify(rescued.trajectory, problem) == ()


def test_gripper_retreat_poses_back_out_along_the_approach_axis():
    pose = eef_pose(Q_A)
    expert = HybridExpert()
    probe = GripperChecker(Obstacles.from_primitives([Cuboid(center=np.array([3.0, 3.0, 3.0]), dims=np.array([0.1] * 3))]))
    lowest = float(np.min((pose[:3, :3] @ probe.centers.T).T[:, 2] + pose[2, 3] - probe.radii))
    slab = Cuboid(center=np.array([pose[0, 3], pose[1, 3], lowest - 0.004 - 0.01]), dims=np.array([0.3, 0.3, 0.02]))
    scene = expert._scene(Obstacles.from_primitives([slab]))
    poses = expert._retreat_poses(scene, pose)
    clear = scene.gripper_exact.clearance(poses)
    assert poses.shape[0] >= 2 and np.all(clear >= 0.0) and clear[0] < 0.03
    assert clear[-1] >= 0.03 or poses[0, 2, 3] - poses[-1, 2, 3] <= -0.15 + 1e-9
    steps = np.diff(poses[:, :3, 3], axis=0)
    np.testing.assert_allclose(steps, np.repeat((-0.01 * pose[:3, 2])[None], len(steps), 0), atol=1e-12)
    np.testing.assert_allclose(poses[:, :3, :3], np.repeat(pose[None, :3, :3], len(poses), 0))
