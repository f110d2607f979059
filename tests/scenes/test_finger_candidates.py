"""Scene candidates and renders follow the finger opening (issue 13): a candidate free with the
paper's fingers (0.025) but touching an obstacle with the fingers open (0.04) is rejected at 0.04;
build_problems passes the job's width to its checks and pairs; renders draw the fingers where they are."""

from __future__ import annotations

import numpy as np
import pytest

from robot.collision.ensemble import CollisionEnsemble
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG
from robot.kinematics import eef_pose, fk, link_index
from robot.primitives import Cuboid, Obstacles
from robot.transforms import matrix_to_quat
from scenes import ProblemMix, Scene, SceneConfigError, build_problems, make_pairs
from scenes.candidates import CandidateChecks, neutral_candidates
from scenes.config import CandidateConfig

Q = np.asarray(NEUTRAL_CONFIG)
HAND = link_index("panda_hand")


def plate_outside_left_finger() -> Obstacles:
    """A 2 × 0.2 × 2 cm plate (hand frame) 6.25 cm along the hand's +y, at the finger pads' height:
    3.6 mm clear of the 0.025 finger's spheres, 9 mm into the 0.04 finger's mesh."""
    t_hand = fk(Q)[HAND]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.0625, 0.09]) + t_hand[:3, 3]
    return Obstacles.from_primitives(
        [Cuboid(center=centre, dims=np.array([0.02, 0.002, 0.02]), quat=matrix_to_quat(t_hand[:3, :3]))])


def test_candidate_checks_follow_the_finger_width():
    obs = plate_outside_left_finger()
    pose = eef_pose(Q[None])
    paper, open_ = CandidateChecks(obs), CandidateChecks(obs, finger_width=0.04)
    try:
        assert paper.finger_width == FINGER_WIDTH and open_.finger_width == 0.04
        assert paper.arm_free(Q[None])[0] and paper.gripper_free(pose)[0] and paper.verified(Q[None])[0]
        assert not open_.verified(Q[None])[0]  # the meshes at 0.04
        assert not open_.arm_free(Q[None])[0] and not open_.gripper_free(pose)[0]
        assert open_.fast.finger_width == 0.04 and open_.fast.mesh_fingers and not paper.fast.mesh_fingers
    finally:
        paper.close()
        open_.close()


def test_neutral_candidate_free_at_0025_is_rejected_at_004():
    scene = Scene("tabletop", plate_outside_left_finger(), {})
    cfg = CandidateConfig(neutral_noise=(0.0, 0.0), batch=2, max_rounds=1)  # every draw is NEUTRAL_CONFIG
    at_paper = neutral_candidates(scene, 1, np.random.default_rng(0), config=cfg)
    at_open = neutral_candidates(scene, 1, np.random.default_rng(0), config=cfg, finger_width=0.04)
    assert len(at_paper) == 1 and np.array_equal(at_paper[0].config, Q)
    assert at_open == []


def test_build_problems_checks_and_carries_the_job_width():
    mix = ProblemMix.only("cubby", "task")
    scene, _, pairs = build_problems(5, 0, mix, candidates_per_set=2, max_pairs=2, finger_width=0.04)
    assert pairs and {p.finger_width for p in pairs} == {0.04}
    assert {p.problem(d).finger_width for p in pairs for d in ("forward", "backward")} == {0.04}
    configs = np.array([c.config for p in pairs for c in (p.start, p.goal)])
    ens = CollisionEnsemble(scene.obstacles, finger_width=0.04)
    try:
        assert not ens.in_collision(configs, mode="any").any()
    finally:
        ens.close()
    _, _, default = build_problems(5, 0, mix, candidates_per_set=2, max_pairs=2)
    assert {p.finger_width for p in default} == {FINGER_WIDTH}


def test_make_pairs_refuses_checks_at_another_width():
    scene, _, _ = build_problems(5, 0, ProblemMix.only("cubby", "task"), candidates_per_set=1, max_pairs=1)
    checks = CandidateChecks(scene.obstacles)
    with pytest.raises(SceneConfigError, match="finger_width 0.025, the pairs at 0.04"):
        make_pairs(scene, "task", np.random.default_rng(0), checks=checks, finger_width=0.04)


@pytest.mark.parametrize("renderer", ["matplotlib", "pybullet"])
def test_render_scene_draws_the_fingers_at_the_width(tmp_path, renderer):
    import matplotlib.image as mpimg

    from scenes.render import render_scene

    # tabletop seed 3: the same candidates at both widths, the hand and the ghost in view
    paper = render_scene("tabletop", 3, tmp_path / "paper.png", renderer=renderer)
    open_ = render_scene("tabletop", 3, tmp_path / "open.png", renderer=renderer, finger_width=0.04)
    a, b = mpimg.imread(paper)[..., :3], mpimg.imread(open_)[..., :3]
    assert a.shape == b.shape
    changed = np.abs(a - b).max(axis=2) > 0.05
    # the images differ, in a few hundred pixels only (the fingers)
    assert 20 <= changed.sum() and changed.mean() < 0.01


def test_gripper_outline_spreads_with_the_width():
    from scenes.render import _gripper_outline

    pose = np.eye(4)
    for w in (0.0, FINGER_WIDTH, 0.04):
        fingers = _gripper_outline(pose, w)[1:3]
        np.testing.assert_allclose(sorted(abs(f[0, 1]) for f in fingers), [w + 0.01] * 2)
