"""The Global expert's reverse-sibling rule: a pair's failed direction made from its accepted
sibling's trajectory reversed in time, verified against its own problem."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from experts import result as rc
from experts.global_expert.config import GlobalExpertConfig
from experts.metrics import max_jerk
from experts.registry import get_expert
from experts.result import ExpertOutcome
from experts.verify import verify
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from scenes.problem import Candidate, PlanningProblem, ProblemPair

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04])
CONFIG = GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0, near_goals=0)


def _q(j0: float) -> np.ndarray:
    q = Q0.copy()
    q[0] = j0
    return q


def _candidate(q):
    return Candidate(config=q, pose=eef_pose(q[None])[0], kind="neutral")


@pytest.fixture(scope="module")
def solved():
    """A wall pair, its expert and the accepted forward outcome (the plan ends at the pair's goal)."""
    hand = eef_pose(Q0[None])[0, :3, 3]
    wall = Cuboid(center=[hand[0] + 0.05, 0.0, 0.25], dims=[0.3, 0.04, 0.5])
    pair = ProblemPair(0, 0, 0, "tabletop", "neutral", Obstacles.from_primitives([TABLE, wall]),
                       _candidate(_q(-0.8)), _candidate(_q(0.8)))
    expert = get_expert("global", CONFIG)
    fwd = expert.solve(pair.problem("forward"), np.random.default_rng(0))
    assert fwd.accepted
    return pair, expert, fwd


def _rescue(expert, pair, fwd, bwd):
    forward, backward = pair.problem("forward"), pair.problem("backward")
    scene = expert._scene(forward.obstacles)
    return expert._rescue_pair(fwd, bwd, forward, backward, scene, np.random.default_rng(1))


def test_a_failed_direction_is_its_accepted_sibling_reversed(solved):
    pair, expert, fwd = solved
    failed = ExpertOutcome.failure("backward", rc.NO_PLAN, plan_time_s=0.7, total_time_s=2.0)
    out_f, out_b = _rescue(expert, pair, fwd, failed)
    assert out_f is fwd
    assert out_b.accepted and out_b.direction == "backward" and out_b.error_codes == ()
    np.testing.assert_array_equal(out_b.trajectory, fwd.trajectory[::-1])
    assert verify(out_b.trajectory, pair.problem("backward")) == ()  # fresh ensemble, its own problem
    assert out_b.plan_time_s == 0.7 and out_b.total_time_s > 2.0  # the failure's time plus the rescue's
    assert out_b.metrics["duration_s"] == fwd.metrics["duration_s"]
    assert out_b.metrics["first_step_ratio"] == pytest.approx(fwd.metrics["last_step_ratio"])
    assert max_jerk(out_b.trajectory) == pytest.approx(max_jerk(fwd.trajectory))
    np.testing.assert_allclose(eef_pose(out_b.trajectory[-1:])[0], pair.start.pose, atol=1e-9)


def test_the_rule_works_both_ways_and_leaves_timeouts_and_pairs_alone(solved):
    pair, expert, fwd = solved
    # the forward failed, the backward (here: the forward reversed) accepted -> the forward rescued
    bwd = dataclasses.replace(fwd, direction="backward", trajectory=fwd.trajectory[::-1].copy())
    failed = ExpertOutcome.failure("forward", rc.ENV_COLLISION, total_time_s=1.0)
    out_f, out_b = _rescue(expert, pair, failed, bwd)
    assert out_b is bwd and out_f.accepted
    np.testing.assert_array_equal(out_f.trajectory, fwd.trajectory)
    # a timeout stays a timeout (the hard limit), and so does a spent budget
    timeout = ExpertOutcome.failure("backward", rc.TIMEOUT, total_time_s=1.0)
    assert _rescue(expert, pair, fwd, timeout)[1] is timeout
    spent = ExpertOutcome.failure("backward", rc.NO_PLAN, total_time_s=CONFIG.time_limit_s)
    assert _rescue(expert, pair, fwd, spent)[1] is spent
    # both accepted or both failed: nothing to do; off: nothing done
    none = ExpertOutcome.failure("backward", rc.NO_PLAN, total_time_s=1.0)
    assert _rescue(expert, pair, ExpertOutcome.failure("forward", rc.NO_PLAN), none)[1] is none
    off = get_expert("global", dataclasses.replace(CONFIG, reverse_sibling=False))
    assert _rescue(off, pair, fwd, none)[1] is none


def test_another_start_is_bridged_when_short_and_refused_when_long(solved):
    pair, expert, fwd = solved
    scene = expert._scene(pair.obstacles)
    end = fwd.trajectory[-1]
    failed = ExpertOutcome.failure("backward", rc.NO_PLAN, total_time_s=1.0)
    for shift, accepted in ((0.05, True), (1.0, False)):
        start = end.copy()
        start[5] += shift  # another start config: the reversed trajectory begins elsewhere
        problem = PlanningProblem(start_config=start, goal=pair.start, obstacles=pair.obstacles,
                                  goal_configs=pair.start.config[None])
        out = expert._from_sibling(fwd, problem, failed, scene, np.random.default_rng(2))
        assert out.accepted == accepted
        if accepted:  # bridged and smoothed again: begins at the start, verified against its problem
            np.testing.assert_allclose(out.trajectory[0], start, atol=1e-12)
            assert verify(out.trajectory, problem) == ()
        else:
            assert out is failed  # 1 rad > bridge_max_joint_rad: not even tried
