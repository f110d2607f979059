"""Issue 14's Hybrid hand rotation: which accepted fabric rollout the expert keeps.

- The rollouts run in the order of `HybridExpert._variants`: with `goal_posture_first` (default) the
  planned poses with the goal-posture attractor first, the start posture second.
- `rotation_retry_deg`: when the first accepted rollout of pass 1 turns the hand more than this, the
  other variants run too and the accepted one turning least is kept. A tabletop problem of job seed
  4711 (configs/paper.yaml's mix; bench/fidelity.py's held-out seed is 424242) where the first
  accepted rollout turns the hand 215° and another accepted one 130°: before the retry the 215° one
  was stored.
- `replan_rotation_deg` (off by default): fresh SE(3) plans also when the kept outcome turns the
  hand more than it; the least-turning accepted outcome of all is kept.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from experts.hybrid.config import HybridExpertConfig
from experts.hybrid.expert import HybridExpert
from experts.verify import verify


def test_goal_posture_rollout_runs_first(paper_job, paper_pair):
    """With a goal configuration on the planned pose, the goal-posture rollout (plain attractor)
    comes first; without `goal_posture_first` the start posture (null space) does; a goal pose
    without configuration keeps the start posture first."""
    _, pair = paper_pair(5, 0)
    problem = pair.problem("forward")
    goal = np.asarray(problem.goal.pose)
    waypoints = np.stack([goal, goal])
    start = np.asarray(problem.start_config)
    for first, expect in ((True, problem.goal.config), (False, start)):
        expert = HybridExpert(dataclasses.replace(paper_job.expert_config("hybrid"), goal_posture_first=first))
        variants = expert._variants(problem, waypoints, goal)
        assert len(variants) == 4
        np.testing.assert_array_equal(variants[0][1], expect)
        assert variants[0][2] is (not first)  # the start posture acts in the null space, the goal's does not
        assert sum(v[1] is not None and np.array_equal(v[1], problem.goal.config) for v in variants) == 2
    from experts.problem_file import UserGoal, UserProblem

    other = UserProblem("pose goal", start, UserGoal("pose", None, goal), problem.obstacles, np.zeros((0, 7)))
    variants = HybridExpert(paper_job.expert_config("hybrid"))._variants(other, waypoints, goal)
    np.testing.assert_array_equal(variants[0][1], start)


def test_retry_keeps_the_rollout_turning_the_hand_least(paper_job, paper_pair):
    """Tabletop scene 5, pair 0, forward (seed 4711): the first accepted rollout (start posture; the
    goal-posture one misses) turns the hand > 200°; the retry finds an accepted one under 150° and
    keeps it. Without the retry (`rotation_retry_deg` = inf, the old rule) the spin is stored."""
    from datagen.sharding import expert_rng

    scene, pair = paper_pair(5, 0)
    assert scene.scene_type == "tabletop"
    cfg = paper_job.expert_config("hybrid")
    rot = {}
    for label, c in (("default", cfg), ("no_retry", dataclasses.replace(cfg, rotation_retry_deg=float("inf"))),
                     ("old", dataclasses.replace(cfg, rotation_retry_deg=float("inf"), goal_posture_first=False))):
        out = HybridExpert(c).solve_pair(pair, expert_rng(4711, 5, 0, "hybrid"))[0]
        assert out.accepted, (label, out.error_codes)
        rot[label] = out.metrics["ee_rotation_deg"]
        if label == "default":
            assert verify(out.trajectory, pair.problem("forward"), config=c.verify, symmetric_grasp=c.symmetric_grasp) == ()
    assert rot["old"] > 200.0 and rot["no_retry"] > 200.0, rot
    assert rot["default"] < cfg.rotation_retry_deg < rot["no_retry"], rot


def test_replans_for_rotation_keep_the_least_turning_outcome(paper_job, paper_pair):
    """Dresser scene 7, pair 1, backward (seed 4711): the given plan's only accepted rollout turns the
    hand > 200°; with `replan_rotation_deg` = 150 a fresh plan's outcome under 150° is kept and
    verifies (off by default: the default stores the spin-free but long turn)."""
    from datagen.sharding import expert_rng

    scene, pair = paper_pair(7, 1)
    assert scene.scene_type == "dresser"
    cfg = paper_job.expert_config("hybrid")
    outs = {}
    for label, c in (("default", cfg), ("replan", dataclasses.replace(cfg, replan_rotation_deg=150.0))):
        out = HybridExpert(c).solve_pair(pair, expert_rng(4711, 7, 1, "hybrid"))[1]
        assert out.accepted, (label, out.error_codes)
        outs[label] = out
    assert outs["default"].metrics["ee_rotation_deg"] > 200.0
    assert outs["replan"].metrics["ee_rotation_deg"] < 150.0
    assert verify(outs["replan"].trajectory, pair.problem("backward"), config=cfg.verify,
                  symmetric_grasp=cfg.symmetric_grasp) == ()
