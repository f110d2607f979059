"""The Global expert's spin rule (issue 14): a start and a goal configuration that wind the hand
opposite ways (robot.winding) force every joint path between them to turn the hand by ~356° for
poses 4° apart; an accepted trajectory turning the hand more than `spin_replan_deg` is planned
again to the IK solutions that turn it least, and the replan is kept when it turns it less.

On this pair (a table only) no free IK solution of the goal pose or its twin winds the hand the
short way (the least bound is 180°: the twin), so the replan cannot go below 180°; measured 365°
before the rule and 287° with it forward. Backward, the replans (to goals of the other winding
and to the least straight-segment rotation) turned the hand more than the 365° they would replace."""

from __future__ import annotations

import dataclasses

import numpy as np

from experts.global_expert.config import GlobalExpertConfig
from experts.global_expert.expert import GlobalExpert, _hand_rotation_deg
from experts.verify import verify
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from robot.transforms import rotation_angle
from robot.winding import min_hand_rotation
from scenes.problem import Candidate, ProblemPair

TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04])
#: a merged-cubby pair of the paper mix (seed 424242, scene 205): q5 near its upper limit at the
#: start, just past it (wrapped to −2.58) at the goal configuration
START = np.array([0.19, 0.07, -0.73, -2.44, 2.73, 2.16, -2.07])
GOAL = np.array([0.01, 0.11, 0.34, -2.39, -2.58, 2.12, -2.71])
CONFIG = GlobalExpertConfig(time_limit_s=60.0)


def _pair() -> ProblemPair:
    def cand(q):
        return Candidate(config=q, pose=eef_pose(q[None])[0], kind="task")

    return ProblemPair(0, 0, 0, "tabletop", "task", Obstacles.from_primitives([TABLE]), cand(START), cand(GOAL))


def test_the_pair_winds_the_hand_the_long_way():
    direct = float(np.degrees(rotation_angle(eef_pose(START)[:3, :3], eef_pose(GOAL)[:3, :3])))
    assert direct < 10.0
    assert np.degrees(min_hand_rotation(START, GOAL))[0] > 350.0


def test_spinning_trajectories_are_planned_again():
    pair = _pair()
    before = GlobalExpert(dataclasses.replace(CONFIG, spin_replan_deg=360.0)).solve_pair(pair, np.random.default_rng(3))
    after = GlobalExpert(CONFIG).solve_pair(pair, np.random.default_rng(3))
    for old, new in zip(before[:1], after[:1]):  # forward (backward: its replans turned the hand more)
        problem = pair.problem(new.direction)
        assert old.accepted and new.accepted, (old.error_codes, new.error_codes)
        assert _hand_rotation_deg(old.trajectory) > 340.0  # the defect: a spin without the rule
        assert _hand_rotation_deg(new.trajectory) < _hand_rotation_deg(old.trajectory) - 45.0
        assert _hand_rotation_deg(new.trajectory) >= np.degrees(min_hand_rotation(new.trajectory[0], new.trajectory[-1]))[0] - 1.0
        assert verify(new.trajectory, problem, symmetric_grasp=True) == ()
        np.testing.assert_allclose(new.trajectory[0], problem.start_config, atol=1e-12)


def test_the_slack_window_is_found_with_fewer_checks_and_the_same_rows():
    """`_free_within_slack` against the rule it replaces (check every candidate, keep the free ones
    within `slack` of the least-turning free one), on random candidates, rotations and validity:
    the same rows in the same order, and never more validity questions than candidates."""
    from experts.global_expert.expert import _free_within_slack

    rng = np.random.default_rng(7)
    saved = 0
    for trial in range(300):
        n = int(rng.integers(0, 60))
        cand = rng.normal(size=(n, 7))
        rot = np.round(rng.uniform(0, 6, size=n), 1)  # ties on purpose
        free = rng.uniform(size=n) < rng.uniform(0.05, 1.0)
        slack = float(rng.uniform(0, 3))
        asked = []

        def valid(q):
            asked.append(len(q))
            rows = [int(np.flatnonzero((cand == r).all(axis=1))[0]) for r in q]
            return free[rows]

        got, got_rot = _free_within_slack(cand, rot, valid, slack)
        if free.any():
            want = free & (rot <= rot[free].min() + slack)
        else:
            want = np.zeros(n, dtype=bool)
        np.testing.assert_array_equal(got, cand[want])
        np.testing.assert_array_equal(got_rot, rot[want])
        assert sum(asked) <= n
        saved += n - sum(asked)
    assert saved > 0  # the point of it: candidates beyond the window are not checked
