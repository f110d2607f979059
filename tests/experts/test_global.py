"""The Global expert on small hand-built scenes: accepted trajectories verify; each failure code."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from experts import result as rc
from experts.exceptions import ExpertConfigError
from experts.global_expert.config import GlobalExpertConfig
from experts.problem_file import parse_problems
from experts.registry import get_expert, with_budget
from experts.verify import verify, within_limits
from robot.collision.spheres import GRIPPER_LINKS, SphereChecker
from robot.constants import ACCELERATION_LIMITS, NEUTRAL_CONFIG, VELOCITY_LIMITS
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from scenes.problem import Candidate, PlanningProblem, ProblemPair

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04])
CONFIG = GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0)  # cap far above the budget: no load-dependent timeouts


def _q(j0: float) -> np.ndarray:
    q = Q0.copy()
    q[0] = j0
    return q


def _candidate(q):
    return Candidate(config=q, pose=eef_pose(q[None])[0], kind="neutral")


def _wall_pair() -> ProblemPair:
    hand = eef_pose(Q0[None])[0, :3, 3]
    wall = Cuboid(center=[hand[0] + 0.05, 0.0, 0.25], dims=[0.3, 0.04, 0.5])  # between the two hands
    obstacles = Obstacles.from_primitives([TABLE, wall])
    return ProblemPair(0, 0, 0, "tabletop", "neutral", obstacles, _candidate(_q(-0.8)), _candidate(_q(0.8)))


def _check_accepted(outcome, problem, exact_goal=False):
    assert outcome.accepted and outcome.error_codes == ()
    traj = outcome.trajectory
    assert traj.shape == (50, 7)
    np.testing.assert_allclose(traj[0], problem.start_config, atol=1e-12)
    if exact_goal:
        np.testing.assert_allclose(traj[-1], problem.goal_configs[0], atol=1e-12)
    else:  # the goal config or another IK solution of the same pose
        np.testing.assert_allclose(eef_pose(traj[-1:])[0], problem.goal.pose, atol=1e-6)
    assert np.all(within_limits(traj))
    assert verify(traj, problem) == ()  # independent re-verification (fresh ensemble)
    assert outcome.metrics["final_position_error_m"] < 1e-6
    assert outcome.plan_time_s > 0 and outcome.total_time_s > 0


def test_solve_pair_forward_and_backward_verified():
    pair = _wall_pair()
    expert = get_expert("global", GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0, near_goals=0))
    fwd, bwd = expert.solve_pair(pair, np.random.default_rng(0))
    assert (fwd.direction, bwd.direction) == ("forward", "backward")
    _check_accepted(fwd, pair.problem("forward"), exact_goal=True)
    _check_accepted(bwd, pair.problem("backward"), exact_goal=True)
    # the wall forces a detour: the straight joint-space line is not what came out
    straight = np.linspace(pair.start.config, pair.goal.config, 50)
    assert np.abs(fwd.trajectory - straight).max() > 0.05
    # both directions come from one plan, smoothed separately
    assert fwd.plan_time_s == bwd.plan_time_s


def test_near_goals_pick_the_ik_branch_nearest_the_start():
    """A goal whose configuration is a far IK branch of its pose: the path ends at a nearer branch."""
    from robot.ik import ik_batch
    from robot.constants import REAL_JOINT_LIMITS

    start = _q(-0.3)
    pose = eef_pose(Q0[None])[0]
    sols, valid = ik_batch(pose[None], np.linspace(REAL_JOINT_LIMITS[6, 0] + 0.1, REAL_JOINT_LIMITS[6, 1] - 0.1, 12)[None])
    cand = sols[valid]
    checker = SphereChecker(Obstacles.from_primitives([TABLE]))
    cand = cand[~checker.in_collision(cand)]
    far = cand[np.argmax(np.linalg.norm(cand - start, axis=1))]
    assert np.linalg.norm(far - start) > 2.0
    obstacles = Obstacles.from_primitives([TABLE])
    pair = ProblemPair(0, 0, 0, "tabletop", "neutral", obstacles, _candidate(start),
                       Candidate(config=far, pose=pose, kind="neutral"))
    fwd, bwd = get_expert("global", CONFIG).solve_pair(pair, np.random.default_rng(3))
    _check_accepted(fwd, pair.problem("forward"))
    _check_accepted(bwd, pair.problem("backward"))
    assert np.linalg.norm(fwd.trajectory[-1] - start) < 0.5 * np.linalg.norm(far - start)
    # the backward direction starts at the far branch (its problem's start): the reversed plan joined to
    # it by a free straight segment (bridged near goal) or, when none is free, a plan of its own
    np.testing.assert_allclose(bwd.trajectory[0], far, atol=1e-12)


def test_solve_single_problem_and_timing_fields():
    problem = _wall_pair().problem("forward")
    out = get_expert("global", CONFIG).solve(problem, np.random.default_rng(1))
    _check_accepted(out, problem)
    assert out.total_time_s >= out.plan_time_s


def test_pose_goal_uses_ik():
    hand = eef_pose(Q0[None])[0]
    problem = parse_problems(
        {"problems": [{"name": "pose", "cuboids": [{"center": [0.6, 0, -0.03], "dims": [1.0, 1.6, 0.04]}],
                       "start": _q(-0.8).tolist(),
                       "goal": {"pose": {"position": (hand[:3, 3] + [0.05, 0.1, 0.0]).tolist(),
                                         "quat": [0.0, 1.0, 0.0, 0.0]}}}]}
    )[0]
    assert problem.goal_configs.shape == (0, 7)
    out = get_expert("global", CONFIG).solve(problem, np.random.default_rng(2))
    assert out.accepted, out.error_codes
    assert out.metrics["final_position_error_m"] < 1e-4 and out.metrics["final_rotation_error_deg"] < 0.1


def test_unreachable_pose_is_no_ik():
    problem = parse_problems(
        {"problems": [{"name": "far", "start": Q0.tolist(),
                       "goal": {"pose": {"position": [2.0, 0.0, 0.5], "quat": [0, 1, 0, 0]}}}]}
    )[0]
    out = get_expert("global", CONFIG).solve(problem, np.random.default_rng(0))
    assert out.error_codes == (rc.NO_IK,) and out.trajectory is None


def _mold(q: np.ndarray, voxel: float = 0.014, band=(0.014, 0.03), pad: float = 0.03) -> list[Cuboid]:
    """Small cubes hugging the gripper at q: the hand can move only ~1 cm, so q is a trapped goal."""
    spheres = SphereChecker(Obstacles())
    c, r = spheres.sphere_centers(q[None])[0], spheres.radii
    grip = spheres.model.indices(GRIPPER_LINKS)
    lo = (c[grip] - r[grip, None]).min(0) - pad
    hi = (c[grip] + r[grip, None]).max(0) + pad
    grid = np.stack(np.meshgrid(*[np.arange(lo[i], hi[i], voxel) for i in range(3)], indexing="ij"), -1).reshape(-1, 3)
    d = (np.linalg.norm(grid[:, None] - c[None], axis=-1) - r[None]).min(axis=1)
    return [Cuboid(center=p, dims=[voxel] * 3) for p in grid[(d >= band[0]) & (d <= band[1])]]


@pytest.mark.parametrize("termination", ["time", "iterations"])
def test_blocked_goal_is_no_plan(termination):
    goal = Q0
    start = _q(Q0[0] - 1.5)
    obstacles = Obstacles.from_primitives(_mold(goal))
    problem = PlanningProblem(start_config=start, goal=_candidate(goal), obstacles=obstacles)
    # The mould has hundreds of cubes, so each check is slow: the safety cap is set far above the
    # planner budget so that the planner's own budget (0.5 s, or 2000 checks) is what ends the search
    # even on a loaded machine; a cap firing would be recorded as `timeout` instead.
    cfg = dataclasses.replace(with_budget(CONFIG, 0.5), termination=termination, max_iterations=2000,
                              time_limit_s=120.0, plan_attempts=1)
    out = get_expert("global", cfg).solve(problem, np.random.default_rng(0))
    assert out.error_codes == (rc.NO_PLAN,)
    if termination == "time":
        assert out.plan_time_s >= 0.45


def test_backward_is_planned_on_its_own_when_the_forward_plan_fails():
    """solve_pair: a forward no_plan no longer decides the backward direction (its goal set, IK
    solutions of the start pose nearest the trapped goal, is another problem); here it is trapped too."""
    goal = Q0
    pair = ProblemPair(0, 0, 0, "tabletop", "neutral", Obstacles.from_primitives(_mold(goal)),
                       _candidate(_q(Q0[0] - 1.5)), _candidate(goal))
    cfg = dataclasses.replace(CONFIG, max_iterations=800, time_limit_s=120.0, plan_attempts=1)
    calls = []
    expert = get_expert("global", cfg)
    solve = expert.solve
    expert.solve = lambda problem, rng, direction="forward": calls.append(direction) or solve(problem, rng, direction)
    fwd, bwd = expert.solve_pair(pair, np.random.default_rng(0))
    assert fwd.error_codes == (rc.NO_PLAN,) and bwd.error_codes == (rc.NO_PLAN,)
    assert calls == ["backward"] and bwd.plan_time_s > 0 and bwd.plan_time_s != fwd.plan_time_s
    off = get_expert("global", dataclasses.replace(cfg, backward_after_no_plan=False))
    assert [o.error_codes for o in off.solve_pair(pair, np.random.default_rng(0))] == [(rc.NO_PLAN,)] * 2


def test_no_plan_is_tried_again_with_a_fresh_seed_and_no_retreat_first():
    """plan_attempts: the first attempt retreats first (the trapped goal's clearance is below
    retreat_first_clearance_m), the second runs the plain attempt (give-up budget) and then the
    retreat fallback (each run draws its OMPL seed from the caller's rng)."""
    goal = Q0
    problem = PlanningProblem(start_config=_q(Q0[0] - 1.5), goal=_candidate(goal),
                              obstacles=Obstacles.from_primitives(_mold(goal)))
    runs = {}
    for attempts in (1, 2):
        cfg = dataclasses.replace(CONFIG, max_iterations=600, retreat_after_iterations=300, time_limit_s=120.0,
                                  retreat_first_clearance_m=0.02, plan_attempts=attempts)
        expert = get_expert("global", cfg)
        calls, run = [], expert._run_planner
        expert._run_planner = lambda *a, **k: calls.append(k.get("give_up_s")) or run(*a, **k)
        out = expert.solve(problem, np.random.default_rng(0))
        assert out.error_codes == (rc.NO_PLAN,)
        runs[attempts] = calls
    assert runs[1] == [None]  # retreat first: the retreat plan only
    assert runs[2] == [None, 300, None]  # then plain (give-up 300 checks) + retreat


def test_second_chances_search_a_share_of_the_budget():
    """retry_budget_share: the certified retry's and the spin rule's AIT* runs search that share of
    `max_iterations` per attempt (the plain attempt's give-up point unchanged); first plans the
    whole budget."""
    import time

    from experts.smoothing import SmoothedPath

    goal, start = Q0, _q(Q0[0] - 1.5)
    cfg = dataclasses.replace(CONFIG, max_iterations=1000, retreat_after_iterations=300, time_limit_s=120.0,
                              retreat_first_clearance_m=0.0, plan_attempts=1, retry_budget_share=0.6)
    expert = get_expert("global", cfg)
    scene = expert._scene(Obstacles.from_primitives(_mold(goal)))
    budgets, run = [], expert._run_planner
    expert._run_planner = lambda sc, a, b, budget, *rest, **k: budgets.append((budget, k.get("give_up_s"))) or run(
        sc, a, b, budget, *rest, **k)
    rng, deadline = np.random.default_rng(0), time.perf_counter() + 120.0
    assert expert._plan(start, goal[None], scene, rng, deadline).path is None
    assert budgets[0] == (1000, 300) and 690 <= budgets[1][0] <= 700  # plain, then the retreat with the rest
    budgets.clear()
    assert expert._plan(start, goal[None], scene, rng, deadline, share=0.6).path is None
    assert budgets[0] == (600, 300) and 290 <= budgets[1][0] <= 300
    shares, plan = [], expert._plan
    expert._plan = lambda *a, **k: shares.append((k.get("share"), k.get("attempts"))) or plan(*a, **k)
    assert expert._certified_retry(np.stack([start, goal]), scene, rng, deadline) is None  # through the mould
    # the spin rule: an accepted trajectory turning the hand ~330° (joint 7 from one limit to the other)
    q7 = np.linspace(-2.85, 2.85, 50)
    spin = np.repeat(Q0[None], 50, axis=0)
    spin[:, 6] = q7
    pose_goal = Candidate(config=spin[-1], pose=eef_pose(spin[-1][None])[0], kind="task")
    problem = PlanningProblem(start_config=spin[0], goal=pose_goal, obstacles=Obstacles.from_primitives([TABLE]))
    free_scene = expert._scene(problem.obstacles)
    expert._despin(spin[0], problem, free_scene, rng, deadline, SmoothedPath(spin, 2.0, "spline", 0, True, "toppra"), None)
    assert shares[0] == (0.6, None) and shares[1:] and all(s == (0.6, 1) for s in shares[1:])
    with pytest.raises(ExpertConfigError, match="retry_budget_share"):
        GlobalExpertConfig(retry_budget_share=0.0)


def test_start_and_goal_invalid():
    pair = _wall_pair()
    bad = pair.start.config.copy()
    bad[3] = -0.01  # outside joint 4's limits
    # a start in the wall: the hand of the neutral config sits inside a box
    hand = eef_pose(Q0[None])[0, :3, 3]
    box = Cuboid(center=hand, dims=[0.1, 0.1, 0.1])
    obstacles = Obstacles.from_primitives([TABLE, box])
    expert = get_expert("global", CONFIG)
    p1 = PlanningProblem(start_config=Q0, goal=_candidate(_q(0.8)), obstacles=obstacles)
    assert expert.solve(p1, np.random.default_rng(0)).error_codes == (rc.START_INVALID,)
    p2 = PlanningProblem(start_config=_q(0.8), goal=_candidate(Q0), obstacles=obstacles)
    assert expert.solve(p2, np.random.default_rng(0)).error_codes == (rc.GOAL_INVALID,)
    p3 = PlanningProblem(start_config=bad, goal=_candidate(_q(0.8)), obstacles=Obstacles.from_primitives([TABLE]))
    assert expert.solve(p3, np.random.default_rng(0)).error_codes == (rc.START_INVALID,)
    fwd, bwd = expert.solve_pair(ProblemPair(0, 0, 1, "tabletop", "neutral", obstacles, _candidate(_q(0.8)), _candidate(Q0)), np.random.default_rng(0))
    assert fwd.error_codes == (rc.GOAL_INVALID,) and bwd.error_codes == (rc.START_INVALID,)


def test_hard_time_limit_records_timeout():
    pair = _wall_pair()
    cfg = GlobalExpertConfig(planner_budget_s=0.3, time_limit_s=0.3)
    fwd, bwd = get_expert("global", cfg).solve_pair(pair, np.random.default_rng(0))
    # either the planner hit the deadline or post-processing started past it: never silently late
    for out in (fwd, bwd):
        assert out.accepted or rc.TIMEOUT in out.error_codes
        assert out.total_time_s < 0.3 + 2.0


def test_velocity_and_acceleration_limits_of_retimed_trajectory():
    """The stored trajectory and its duration (metrics["duration_s"]) respect the Panda's limits, and
    re-smoothing that collision-free trajectory (a valid path, unlike the straight start→goal line
    through the wall) gives a valid spline whose retiming respects them too."""
    from experts.smoothing import smooth_path

    expert = get_expert("global", CONFIG)
    pair = _wall_pair()
    problem = pair.problem("forward")
    fwd, _ = expert.solve_pair(pair, np.random.default_rng(0))
    assert fwd.accepted
    scene = expert._scene(problem.obstacles)
    sm = smooth_path(fwd.trajectory, is_valid=scene.is_valid)
    assert sm.valid and sm.retiming == "toppra"
    for traj, duration in ((fwd.trajectory, fwd.metrics["duration_s"]), (sm.trajectory, sm.duration_s)):
        assert duration > 0
        dt = duration / 49
        assert np.all(np.abs(np.diff(traj, axis=0)) / dt <= VELOCITY_LIMITS * (1 + 1e-6))
        assert np.all(np.abs(np.diff(traj, n=2, axis=0)) / dt**2 <= ACCELERATION_LIMITS * (1 + 1e-6))
        steps = np.linalg.norm(np.diff(traj, axis=0), axis=1)
        # a ramp, not a rest-to-rest bell (≈ 0.004): this short move never cruises, so it sits near
        # the 2/49 floor of an acceleration-limited profile (tests/experts/test_smoothing.py)
        assert steps[0] >= 0.03 * steps.mean()


def test_config_validation():
    from experts.exceptions import ExpertConfigError, UnknownExpertError

    with pytest.raises(ExpertConfigError, match="planner_budget_s"):
        GlobalExpertConfig(planner_budget_s=0)
    with pytest.raises(ExpertConfigError, match="time_limit_s"):
        GlobalExpertConfig(planner_budget_s=5, time_limit_s=1)
    with pytest.raises(UnknownExpertError, match="valid experts: global, hybrid"):
        get_expert("astar")
    with pytest.raises(ExpertConfigError, match="unknown global expert config field"):
        get_expert("global", {"budget": 1})
    assert with_budget(GlobalExpertConfig(), 20.0).time_limit_s >= 20.0


def test_retreat_backs_the_hand_out_along_its_approach_axis():
    from experts.global_expert.retreat import retreat_path

    hand = eef_pose(Q0[None])[0]
    # a slab just under the fingertips: the neutral hand points down, so the way out is up
    free = SphereChecker(Obstacles.from_primitives([Cuboid(center=[3.0, 3.0, 3.0], dims=[0.1, 0.1, 0.1])]))
    centres = free.sphere_centers(Q0[None])[0]
    near = np.linalg.norm(centres[:, :2] - hand[:2, 3], axis=1) < 0.12  # the gripper's spheres
    lowest = float(np.min(centres[near, 2] - free.radii[near]))
    slab = Cuboid(center=[hand[0, 3], hand[1, 3], lowest - 0.005 - 0.01], dims=[0.3, 0.3, 0.02])
    obstacles = Obstacles.from_primitives([slab])
    checker = SphereChecker(obstacles)
    start_clearance = float(checker.min_distance(Q0[None])[0])
    assert 0 < start_clearance < 0.03

    def is_valid(q):
        return within_limits(q) & ~checker.in_collision(q)

    path = retreat_path(Q0, is_valid, checker.min_distance, clearance_m=0.03)
    assert path.shape[0] >= 2 and np.all(is_valid(path))
    np.testing.assert_allclose(path[0], Q0)
    poses = eef_pose(path)
    rise = poses[:, 2, 3] - hand[2, 3]
    assert np.all(np.diff(rise) > 0)  # straight back along -z of the gripper (up)
    np.testing.assert_allclose(poses[:, :2, 3], np.repeat(hand[None, :2, 3], len(path), 0), atol=2e-3)
    assert float(checker.min_distance(path[-1:])[0]) >= 0.03 or rise[-1] >= 0.15 - 1e-6
