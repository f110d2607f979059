"""robot.collision.scene_checks.SceneCheckers: each checker built once per (obstacles, finger width),
built as the candidates and experts built their own before (same answers), released by close()."""

from __future__ import annotations

import numpy as np
import pytest

from robot.collision.ensemble import CollisionEnsemble
from robot.collision.pairs import MESH_SELF_COLLISION_IGNORE
from robot.collision.scene_checks import SceneCheckers
from robot.collision.spheres import SphereChecker
from robot.constants import FINGER_WIDTH, JOINT_LIMITS
from robot.primitives import Cuboid, Obstacles

OBS = Obstacles.from_primitives([Cuboid(center=np.array([0.5, 0.0, 0.3]), dims=np.array([0.2, 0.6, 0.02]))])
Q = np.random.default_rng(4).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (64, 7))


def test_each_checker_is_built_once_and_lazily():
    checks = SceneCheckers(OBS)
    assert checks.peek("ensemble") is None and checks.peek("spheres") is None
    assert checks.spheres is checks.spheres and checks.screen is checks.screen
    ens = checks.ensemble
    assert checks.ensemble is ens and checks.peek("ensemble") is ens
    calls = []
    made = checks.get("gripper", lambda: calls.append(1) or object())
    assert checks.get("gripper", lambda: calls.append(1) or object()) is made and calls == [1]
    checks.close()
    assert checks.peek("ensemble") is None and checks.ensemble is not ens  # rebuilt on a later use
    checks.close()
    checks.close()  # twice is safe


@pytest.mark.parametrize("width", [FINGER_WIDTH, 0.04])
def test_checkers_answer_as_the_ones_they_replace(width):
    checks = SceneCheckers(OBS, width)
    spheres = SphereChecker(OBS, finger_width=width, mesh_fingers=width != FINGER_WIDTH)
    screen = SphereChecker(OBS, self_collision_ignore=MESH_SELF_COLLISION_IGNORE, finger_width=width)
    ens = CollisionEnsemble(OBS, finger_width=width)
    try:
        assert checks.spheres.finger_width == width and checks.spheres.mesh_fingers == (width != FINGER_WIDTH)
        assert np.array_equal(checks.spheres.in_collision(Q), spheres.in_collision(Q))
        assert np.array_equal(checks.screen.self_collision(Q), screen.self_collision(Q))
        assert np.array_equal(checks.ensemble.in_collision(Q, mode="any"), ens.in_collision(Q, mode="any"))
        assert checks.ensemble.finger_width == width
    finally:
        checks.close()
        ens.close()


def test_serves_by_identity_and_width():
    checks = SceneCheckers(OBS, 0.04)
    twin = Obstacles.from_primitives(list(OBS.primitives()))
    assert checks.serves(OBS, 0.04)
    assert not checks.serves(OBS, FINGER_WIDTH) and not checks.serves(twin, 0.04)
    with pytest.raises(ValueError, match="finger_width must be"):
        SceneCheckers(OBS, 0.05)


def test_candidates_and_both_experts_share_the_one_cache():
    """CandidateChecks and both experts' per-scene objects hold a SceneCheckers, reused for the same
    Obstacles object and width, new for another width."""
    from experts.global_expert.expert import GlobalExpert
    from experts.hybrid.expert import HybridExpert
    from scenes.candidates import CandidateChecks

    cand = CandidateChecks(OBS, finger_width=0.04)
    assert isinstance(cand.checkers, SceneCheckers) and cand.fast is cand.checkers.spheres
    assert cand.ensemble is cand.checkers.ensemble
    cand.close()
    for expert in (GlobalExpert(), HybridExpert()):
        scene = expert._scene(OBS)
        assert isinstance(scene.checks, SceneCheckers) and expert._scene(OBS) is scene
        assert scene.checks.serves(OBS, FINGER_WIDTH)
        opened = expert._scene(OBS, 0.04)
        assert opened is not scene and opened.checks.finger_width == 0.04
    scene = GlobalExpert()._scene(OBS)
    assert scene.ensemble is None and scene.get_ensemble() is scene.ensemble is scene.checks.ensemble
    assert scene.get_screen() is scene.checks.screen
    hybrid = HybridExpert()._scene(OBS)
    assert hybrid._ensemble is None and hybrid.ensemble is hybrid._ensemble
    assert hybrid.gripper_exact is hybrid.gripper_exact and hybrid.screen is hybrid.checks.screen


def test_open_fingers_decide_on_the_one_scene_ensemble():
    """At 0.04 finger-only contacts go to the meshes: the planning sphere checkers (the cache's and
    the Global expert's two) use the scene's one CollisionEnsemble instead of building their own."""
    from experts.global_expert.expert import GlobalExpert
    from robot.constants import NEUTRAL_CONFIG
    from robot.kinematics import fk, link_index
    from robot.transforms import matrix_to_quat

    q = np.asarray(NEUTRAL_CONFIG)
    t_hand = fk(q)[link_index("panda_hand")]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.071, 0.09]) + t_hand[:3, 3]
    plate = Obstacles.from_primitives(
        [Cuboid(center=centre, dims=np.array([0.02, 0.002, 0.02]), quat=matrix_to_quat(t_hand[:3, :3]))])
    checks = SceneCheckers(plate, 0.04)
    assert not checks.spheres.in_collision(q)  # only a finger sphere touches: decided by the meshes
    assert checks.peek("ensemble") is not None and checks.spheres._mesh is checks.peek("ensemble")
    scene = GlobalExpert()._scene(plate, 0.04)
    scene.is_valid(q)
    scene.strictly_valid(q[None])
    scene.is_valid(q)
    ens = scene.checks.peek("ensemble")
    assert ens is not None and scene.checker._mesh is ens and scene._ends_checker()._mesh is ens
