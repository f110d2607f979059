"""Global expert solve_pair: one plan serves both directions (bridged near goals); retreat first from
a start with tiny clearance."""

from __future__ import annotations

import numpy as np

from experts.global_expert.config import GlobalExpertConfig
from experts.global_expert.expert import GlobalExpert
from experts.grasp import flip
from experts.verify import verify
from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.ik import ik_batch
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from robot.transforms import pose7_to_matrix
from scenes.problem import Candidate, ProblemPair

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04])


def _counting(expert: GlobalExpert) -> list:
    """Records the give_up argument of every AIT* run of `expert` (the real planner still runs)."""
    calls: list = []
    run = expert._run_planner

    def counted(*args, **kwargs):
        calls.append(kwargs.get("give_up_s"))
        return run(*args, **kwargs)

    expert._run_planner = counted
    return calls


def _far_branch_pair() -> ProblemPair:
    """Start near neutral; goal configuration a far IK branch of the neutral pose (open table)."""
    start = Q0.copy()
    start[0] = -0.3
    pose = eef_pose(Q0[None])[0]
    sols, valid = ik_batch(pose[None], np.linspace(REAL_JOINT_LIMITS[6, 0] + 0.1, REAL_JOINT_LIMITS[6, 1] - 0.1, 12)[None])
    cand = sols[valid]
    obstacles = Obstacles.from_primitives([TABLE])
    cand = cand[~SphereChecker(obstacles).in_collision(cand)]
    # the farthest branch whose straight segment to the near solutions is free enough to bridge is not
    # known up front: take a moderately far one (second quartile of distance)
    d = np.linalg.norm(cand - start, axis=1)
    far = cand[np.argsort(d)[len(d) // 2]]
    return ProblemPair(0, 0, 0, "tabletop", "neutral", obstacles,
                       Candidate(config=start, pose=eef_pose(start[None])[0], kind="neutral"),
                       Candidate(config=far, pose=pose, kind="neutral"))


def _accepted(out, problem):
    assert out.accepted, out.error_codes
    np.testing.assert_allclose(out.trajectory[0], problem.start_config, atol=1e-12)
    reached = pose7_to_matrix(out.target_pose)  # the goal pose or its symmetric twin
    assert np.allclose(reached, problem.goal.pose, atol=1e-9) or np.allclose(reached, flip(problem.goal.pose), atol=1e-9)
    np.testing.assert_allclose(eef_pose(out.trajectory[-1:])[0], reached, atol=1e-6)
    assert verify(out.trajectory, problem, symmetric_grasp=True) == ()


#: bridge caps that let any free bridge through (the behaviour before the caps)
UNCAPPED = dict(bridge_max_joint_rad=10.0, bridge_max_rotation_deg=1e4)


def test_long_bridges_are_refused_and_the_backward_direction_is_planned():
    """The far branch is more than the default caps away from the near branch the plan ends at: no
    bridge (it would swing the arm through a long straight joint segment), a backward plan instead."""
    pair = _far_branch_pair()
    cfg = GlobalExpertConfig(near_goals=4)
    expert = GlobalExpert(cfg)
    calls = _counting(expert)
    fwd, bwd = expert.solve_pair(pair, np.random.default_rng(3))
    _accepted(fwd, pair.problem("forward"))
    _accepted(bwd, pair.problem("backward"))
    gap = np.abs(fwd.trajectory[-1] - pair.goal.config).max()
    assert gap > cfg.bridge_max_joint_rad  # the bridge would have been long
    assert len(calls) == 2  # so the backward direction was planned on its own
    assert not expert._bridge_free(np.asarray(pair.goal.config), fwd.trajectory[-1], expert._scene(pair.obstacles))


def test_bridge_caps_in_joint_and_hand_rotation():
    expert = GlobalExpert(GlobalExpertConfig())
    scene = expert._scene(Obstacles.from_primitives([TABLE]))
    a = Q0.copy()
    b = a.copy()
    b[1] += 0.3  # short, little hand rotation
    assert expert._bridge_free(a, b, scene)
    c = a.copy()
    c[1] += 0.6  # beyond 0.5 rad on one joint
    assert not expert._bridge_free(a, c, scene)
    d = a.copy()
    d[6] += 0.45  # within 0.5 rad, but the hand turns 26° > 20° about its axis
    assert not expert._bridge_free(a, d, scene)
    loose = GlobalExpert(GlobalExpertConfig(**UNCAPPED))
    assert loose._bridge_free(a, c, loose._scene(scene.obstacles)) and loose._bridge_free(a, d, loose._scene(scene.obstacles))


def test_bridged_near_goals_give_one_plan_for_both_directions():
    pair = _far_branch_pair()
    cfg = GlobalExpertConfig(near_goals=4, **UNCAPPED)
    expert = GlobalExpert(cfg)
    calls = _counting(expert)
    fwd, bwd = expert.solve_pair(pair, np.random.default_rng(3))
    _accepted(fwd, pair.problem("forward"))
    _accepted(bwd, pair.problem("backward"))
    assert len(calls) == 1  # the backward direction is the forward plan reversed
    assert fwd.plan_time_s == bwd.plan_time_s
    # without bridging the plan ends at a near branch and the backward direction is planned again
    plain = GlobalExpert(GlobalExpertConfig(near_goals=4, bridge_backward=False, **UNCAPPED))
    plain_calls = _counting(plain)
    fwd2, bwd2 = plain.solve_pair(pair, np.random.default_rng(3))
    assert np.abs(fwd2.trajectory[-1] - pair.goal.config).max() > 0.1  # ended at another branch
    assert len(plain_calls) == 2
    _accepted(bwd2, pair.problem("backward"))


def _pocket_pair() -> ProblemPair:
    """The neutral hand 1.5 mm above a slab (a start with tiny clearance); goal rotated away."""
    hand = eef_pose(Q0[None])[0]
    free = SphereChecker(Obstacles.from_primitives([Cuboid(center=[3.0, 3.0, 3.0], dims=[0.1, 0.1, 0.1])]))
    centres = free.sphere_centers(Q0[None])[0]
    near = np.linalg.norm(centres[:, :2] - hand[:2, 3], axis=1) < 0.12
    lowest = float(np.min(centres[near, 2] - free.radii[near]))
    slab = Cuboid(center=[hand[0, 3], hand[1, 3], lowest - 0.0015 - 0.01], dims=[0.3, 0.3, 0.02])
    obstacles = Obstacles.from_primitives([slab])
    goal = Q0.copy()
    goal[0] = 1.2
    goal[3] += 0.5
    return ProblemPair(0, 0, 0, "tabletop", "neutral", obstacles,
                       Candidate(config=Q0.copy(), pose=hand, kind="neutral"),
                       Candidate(config=goal, pose=eef_pose(goal[None])[0], kind="neutral"))


def test_tiny_start_clearance_retreats_first():
    pair = _pocket_pair()
    checker = SphereChecker(pair.problem("forward").obstacles)
    assert 0 < float(checker.min_distance(Q0[None])[0]) < 0.005
    assert float(checker.min_distance(np.asarray(pair.goal.config)[None])[0]) > 0.005
    expert = GlobalExpert(GlobalExpertConfig())
    calls = _counting(expert)
    fwd, bwd = expert.solve_pair(pair, np.random.default_rng(0))
    _accepted(fwd, pair.problem("forward"))
    _accepted(bwd, pair.problem("backward"))
    assert calls[0] is None  # no plain first attempt with a give-up budget: the retreat fallback at once
    late = GlobalExpert(GlobalExpertConfig(retreat_first_clearance_m=0.0))
    late_calls = _counting(late)
    late.solve_pair(pair, np.random.default_rng(0))
    assert late_calls[0] == GlobalExpertConfig().retreat_after_iterations
