"""Candidates and problems with the real IK and the real checkers (sphere model screening, the
pybullet + FCL ensemble verifying): collision-free starts and targets, targets in their volumes,
pair structure, ids, JSON round trips and bit-identical determinism."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robot.collision.ensemble import CollisionEnsemble
from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from schemas.ids import problem_id, scene_id
from scenes import (
    CandidateConfig,
    PlanningProblem,
    ProblemMix,
    ProblemPair,
    Scene,
    SceneRejected,
    build_problems,
    generate_scene,
    make_pairs,
)
from scenes.candidates import neutral_candidates
from scenes.volumes import contains

CASES = [(t, p) for t in ("tabletop", "cubby", "merged_cubby", "dresser") for p in ("task", "neutral")]


@pytest.fixture(scope="module")
def built():
    """One scene per (type, problem type), 3 candidates per set (9 pairs each)."""
    out = {}
    for k, (scene_type, problem_type) in enumerate(CASES):
        out[scene_type, problem_type] = build_problems(
            11, k, ProblemMix.only(scene_type, problem_type), candidates_per_set=3
        )
    return out


@pytest.mark.parametrize("case", CASES, ids=lambda c: "/".join(c))
def test_starts_and_targets_are_valid(built, case):
    scene, problem_type, pairs = built[case]
    scene_type = case[0]
    assert scene.scene_type == scene_type and problem_type == case[1]
    # all ordered pairs of the two sets (a set may come out smaller than asked in a hard scene)
    n_a = len({id(p.start) for p in pairs})
    n_b = len({id(p.goal) for p in pairs})
    assert 1 <= n_a <= 3 and 1 <= n_b <= 3 and len(pairs) == n_a * n_b
    assert {(id(p.start), id(p.goal)) for p in pairs}.__len__() == len(pairs)
    assert [p.pair_index for p in pairs] == list(range(len(pairs)))
    cands = [p.start for p in pairs] + [p.goal for p in pairs]
    q = np.array([c.config for c in cands])
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    assert np.all((q >= lo - 1e-9) & (q <= hi + 1e-9))
    ens = CollisionEnsemble(scene.obstacles)
    try:
        assert not ens.in_collision(q, mode="any").any()
    finally:
        ens.close()
    spheres = SphereChecker(scene.obstacles)
    poses = np.array([c.pose for c in cands])
    assert not spheres.gripper_collision(poses).any()
    np.testing.assert_allclose(eef_pose(q), poses, atol=1e-6)
    for c in cands:
        if c.kind == "task" and scene_type != "tabletop":
            assert c.volume is not None and contains(c.volume, c.position)
            assert len(c.negative_volumes) == len(scene.volumes) - 1
            assert not any(contains(v, c.position) for v in c.negative_volumes)
        else:
            assert c.volume is None and c.negative_volumes == ()
    if problem_type == "neutral":
        assert all(p.start.kind == "neutral" and p.goal.kind == "task" for p in pairs)
    else:
        assert all(p.start.kind == "task" and p.goal.kind == "task" for p in pairs)
        if scene.task_regions is not None:
            a, b = (scene.regions[i].name for i in scene.task_regions)
            assert {p.start.region for p in pairs} == {a} and {p.goal.region for p in pairs} == {b}
            if scene_type != "merged_cubby":
                assert all(p.start.volume is not p.goal.volume for p in pairs)
            else:
                assert all(np.array_equal(p.start.volume.center, p.goal.volume.center) for p in pairs)


def test_task_target_orientations(built):
    for (scene_type, problem_type), (scene, _, pairs) in built.items():
        for p in pairs:
            for c in (p.start, p.goal):
                if c.kind != "task":
                    continue
                z = c.pose[:3, 2]
                if scene_type == "tabletop":
                    assert z[2] < -np.cos(np.pi / 4) * np.cos(np.pi / 8) + 1e-9  # a grasp from above
                elif scene_type == "dresser":
                    np.testing.assert_allclose(z, [0, 0, -1], atol=1e-9)  # pointing down
                else:
                    yaw = scene.params["yaw"]
                    into = np.array([np.cos(yaw), np.sin(yaw), 0.0])
                    assert abs(z[2]) < 1e-9 and z @ into >= np.cos(np.pi / 4) - 1e-9  # into the pocket


def test_pairs_and_directions(built):
    scene, _, pairs = built["cubby", "task"]
    pair = pairs[4]
    fwd, bwd = pair.problem("forward"), pair.direction("backward")
    assert isinstance(fwd, PlanningProblem)
    np.testing.assert_array_equal(fwd.start_config, pair.start.config)
    np.testing.assert_array_equal(fwd.goal_configs, pair.goal.config[None])
    np.testing.assert_array_equal(bwd.start_config, pair.goal.config)
    assert bwd.goal is pair.start and fwd.goal is pair.goal
    assert fwd.scene_type == "cubby" and fwd.problem_type == "task" and fwd.name.endswith("/p4/forward")
    np.testing.assert_array_equal(fwd.target_pose, pair.goal.pose)
    assert pair.problem_id("backward", "hybrid") == problem_id(11, 2, 4, "backward", "hybrid")
    assert pair.scene_id == scene_id(11, 2)
    ids = {p.problem_id(d, e) for p in pairs for d in ("forward", "backward") for e in ("global", "hybrid")}
    assert len(ids) == 4 * len(pairs)
    with pytest.raises(ValueError, match="direction must be one of forward, backward"):
        pair.problem("sideways")


def test_json_round_trips(built):
    scene, _, pairs = built["dresser", "task"]
    again = Scene.from_dict(json.loads(json.dumps(scene.to_dict())))
    assert again.to_dict() == scene.to_dict()
    assert again.config == scene.config
    pair = pairs[0]
    p2 = ProblemPair.from_dict(json.loads(json.dumps(pair.to_dict())))
    assert p2.to_dict() == pair.to_dict()
    np.testing.assert_array_equal(p2.goal.pose, pair.goal.pose)
    prob = pair.problem("backward")
    prob2 = PlanningProblem.from_dict(json.loads(json.dumps(prob.to_dict())))
    assert prob2.to_dict() == prob.to_dict()
    with pytest.raises(ValueError, match="start_config must be 7 finite joint angles"):
        PlanningProblem(start_config=np.zeros(6), goal=pair.goal, obstacles=pair.obstacles)


def test_build_problems_is_deterministic(built):
    scene, ptype, pairs = built["merged_cubby", "task"]
    k = CASES.index(("merged_cubby", "task"))
    scene2, ptype2, pairs2 = build_problems(11, k, ProblemMix.only("merged_cubby", "task"), candidates_per_set=3)
    assert json.dumps(scene.to_dict()) == json.dumps(scene2.to_dict())
    assert [json.dumps(p.to_dict()) for p in pairs] == [json.dumps(p.to_dict()) for p in pairs2]
    scene3, _, pairs3 = build_problems(12, k, ProblemMix.only("merged_cubby", "task"), candidates_per_set=3)
    assert json.dumps(scene3.to_dict()) != json.dumps(scene.to_dict())


def test_mix_draw_and_max_pairs():
    scene, ptype, pairs = build_problems(3, 5, ProblemMix(), candidates_per_set=7, max_pairs=2)
    assert len(pairs) == 2 and {p.scene_index for p in pairs} == {5}
    assert [p.pair_index for p in pairs] == [0, 1]
    assert ptype in ("neutral", "task") and scene.scene_type in ("tabletop", "cubby", "merged_cubby", "dresser")
    assert isinstance(scene.params["rejected_attempts"], list)


def test_neutral_noise_is_symmetric_and_configurable():
    scene = generate_scene("cubby", None, np.random.default_rng(4))
    cfg = CandidateConfig(verify_with_ensemble=False, batch=64)
    cands = neutral_candidates(scene, 40, np.random.default_rng(0), config=cfg)
    d = np.array([c.config for c in cands]) - NEUTRAL_CONFIG
    assert (d < -0.05).any() and (d > 0.05).any() and np.all(np.abs(d) <= 0.25 + 1e-12)
    one_sided = CandidateConfig(neutral_noise=(0.0, 0.25), verify_with_ensemble=False, batch=64)
    d = np.array([c.config for c in neutral_candidates(scene, 20, np.random.default_rng(0), config=one_sided)]) - NEUTRAL_CONFIG
    assert np.all(d >= -1e-12)


def test_exhausted_candidates_are_a_recorded_rejection():
    # a cubby whose pockets are too shallow for any hand: every attempt is rejected with a reason
    from scenes import scene_config

    tight = scene_config("cubby", depth=(0.02, 0.03), thickness=(0.01, 0.011))
    cfg = CandidateConfig(max_rounds=1, batch=4, ik_retries=16, verify_with_ensemble=False)
    with pytest.raises(SceneRejected) as info:
        build_problems(0, 0, ProblemMix.only("cubby", "task"), {"cubby": tight}, 2, candidate_config=cfg, max_attempts=2)
    assert info.value.reason == "attempts_exhausted"
    assert info.value.attempts and set(info.value.attempts) <= {"no_start_candidates", "no_target_candidates"}
    scene = generate_scene("cubby", tight, np.random.default_rng(0))
    with pytest.raises(SceneRejected, match="no_start_candidates"):
        make_pairs(scene, "task", np.random.default_rng(0), 2, candidate_config=cfg)
