"""Symmetric grasps (experts.grasp): T and T·Rz(π) are the same parallel-gripper grasp.

Both experts must accept a target whose twin is what the start's hand faces, judge the orientation
against the nearer twin, and report the twin reached as the outcome's target_pose.
"""

from __future__ import annotations

import numpy as np
import pytest

from experts import result as rc
from experts.global_expert.config import GlobalExpertConfig
from experts.grasp import flip, nearer_twin, rotation_to_nearer, twins
from experts.hybrid.config import HybridExpertConfig
from experts.registry import get_expert
from experts.verify import target_pose_for, verify
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from robot.transforms import matrix_to_pose7, pose7_to_matrix, rot_z, rotation_angle
from scenes.problem import Candidate, PlanningProblem

TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04])


def _hand_rotation_deg(traj: np.ndarray) -> float:
    r = eef_pose(traj)[:, :3, :3]
    return float(np.degrees(rotation_angle(r[:-1], r[1:]).sum()))


def test_flip_is_an_involution_about_the_approach_axis():
    T = eef_pose(np.asarray(NEUTRAL_CONFIG)[None])[0]
    F = flip(T)
    np.testing.assert_allclose(flip(F), T, atol=1e-15)
    np.testing.assert_allclose(F[:3, 3], T[:3, 3])  # same origin
    np.testing.assert_allclose(F[:3, 2], T[:3, 2])  # same approach axis
    np.testing.assert_allclose(F[:3, :3], T[:3, :3] @ rot_z(np.pi), atol=1e-12)
    assert float(rotation_angle(T[:3, :3], F[:3, :3])) == pytest.approx(np.pi)
    assert twins(T).shape == (2, 4, 4) and twins(T, symmetric=False).shape == (1, 4, 4)


def test_nearer_twin_and_rotation_to_it():
    T = eef_pose(np.asarray(NEUTRAL_CONFIG)[None])[0]
    R_near_twin = flip(T)[:3, :3] @ rot_z(0.2)  # 0.2 rad from the twin, π − 0.2 from T
    np.testing.assert_allclose(nearer_twin(T, R_near_twin), flip(T))
    np.testing.assert_allclose(nearer_twin(T, R_near_twin, symmetric=False), T)
    np.testing.assert_allclose(nearer_twin(T, T[:3, :3] @ rot_z(0.2)), T)
    assert rotation_to_nearer(R_near_twin, T) == pytest.approx(0.2)
    assert rotation_to_nearer(R_near_twin, T, symmetric=False) == pytest.approx(np.pi - 0.2)


def _twin_problem(pose_goal: bool = False):
    """Start with the hand turned π about its approach axis from the goal pose (q7 + π), 12 cm away.

    The requested target T needs a 180° turn of the hand; its twin T·Rz(π) needs almost none.
    `pose_goal`: the goal is a bare pose (as `mpigen plan` pose goals), else a scene-style
    candidate with the configuration that reaches T.
    """
    q_goal = np.asarray(NEUTRAL_CONFIG, dtype=np.float64).copy()
    q_goal[6] = -2.5
    q_start = q_goal.copy()
    q_start[0] += 0.25
    q_start[6] += np.pi  # 0.64 rad: within joint 7's limits
    T_goal = eef_pose(q_goal[None])[0]
    if pose_goal:
        from experts.problem_file import UserGoal, UserProblem

        return UserProblem("twin", q_start, UserGoal("pose", None, T_goal), Obstacles.from_primitives([TABLE]),
                           np.zeros((0, 7))), T_goal
    problem = PlanningProblem(
        start_config=q_start,
        goal=Candidate(config=q_goal, pose=T_goal, kind="task"),
        obstacles=Obstacles.from_primitives([TABLE]),
        goal_configs=q_goal[None],
    )
    return problem, T_goal


@pytest.mark.parametrize("name, pose_goal", [("global", False), ("global", True), ("hybrid", True)])
def test_expert_reaches_the_twin_and_reports_it(name, pose_goal):
    problem, T_goal = _twin_problem(pose_goal)
    if name == "global":
        config = GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0)
    else:
        config = HybridExpertConfig(time_limit_s=30.0)
    expert = get_expert(name, config)
    out = expert.solve(problem, np.random.default_rng(0))
    assert out.accepted, out.error_codes
    final = eef_pose(out.trajectory[-1:])[0]
    twin = flip(T_goal)
    # it reached the twin (the nearer one), and says so
    assert float(np.degrees(rotation_angle(final[:3, :3], twin[:3, :3]))) < 15.0
    np.testing.assert_allclose(pose7_to_matrix(out.target_pose), twin, atol=1e-9)
    np.testing.assert_allclose(target_pose_for(problem, out.trajectory[-1], symmetric_grasp=True), twin, atol=1e-12)
    # the orientation error is measured against the nearer twin: small; against T it is ≈ 180°
    assert out.metrics["final_rotation_error_deg"] < 15.0
    assert verify(out.trajectory, problem, symmetric_grasp=True) == ()
    assert rc.MISS_ORIENTATION in verify(out.trajectory, problem, symmetric_grasp=False)
    # no half turn of the hand on the way
    assert _hand_rotation_deg(out.trajectory) < 60.0


def test_hybrid_accepts_the_twin_it_reaches_for_a_candidate_goal():
    """A scene-style goal (with its configuration) is planned to as given; whichever twin the
    rollout ends at is the one verified and stored."""
    problem, T_goal = _twin_problem()
    out = get_expert("hybrid", HybridExpertConfig(time_limit_s=30.0)).solve(problem, np.random.default_rng(0))
    assert out.accepted, out.error_codes
    reached = pose7_to_matrix(out.target_pose)
    assert np.allclose(reached, T_goal, atol=1e-9) or np.allclose(reached, flip(T_goal), atol=1e-9)
    np.testing.assert_allclose(reached, target_pose_for(problem, out.trajectory[-1], symmetric_grasp=True), atol=1e-12)
    assert verify(out.trajectory, problem, symmetric_grasp=True) == ()


def test_symmetric_grasp_off_keeps_the_requested_target():
    problem, T_goal = _twin_problem()
    out = get_expert("global", GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0, symmetric_grasp=False)).solve(
        problem, np.random.default_rng(0))
    assert out.accepted, out.error_codes
    np.testing.assert_allclose(pose7_to_matrix(out.target_pose), T_goal, atol=1e-9)
    np.testing.assert_allclose(out.target_pose, matrix_to_pose7(T_goal), atol=1e-9)
    assert verify(out.trajectory, problem) == ()
