"""The solver child builds each scene's collision checkers once: the candidates' SceneCheckers (sphere
model + pybullet/FCL mesh ensemble) is handed to both experts, and the outcomes are the ones the
experts reach with checkers of their own (issue 11)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.config import JobConfig


def _job(experts: str = "both", **scenes) -> dict:
    return JobConfig.from_mapping({
        "num_scenes": 1, "experts": experts, "seed": 5,
        "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 1, **scenes},
    }).to_dict()


def test_build_problems_with_checkers_is_build_problems_plus_the_open_checkers():
    from scenes import ProblemMix
    from scenes.generate import build_problems, build_problems_with_checkers

    mix = ProblemMix((("cubby", "task", 1.0),))
    scene, ptype, pairs = build_problems(3, 1, mix, None, 2, 3)
    scene2, ptype2, pairs2, checkers = build_problems_with_checkers(3, 1, mix, None, 2, 3)
    try:
        assert ptype2 == ptype and len(pairs2) == len(pairs) > 0
        assert np.array_equal(scene2.obstacles.cuboid_centers, scene.obstacles.cuboid_centers)
        for a, b in zip(pairs, pairs2):
            assert np.array_equal(a.start.config, b.start.config) and np.array_equal(a.goal.config, b.goal.config)
        assert all(checkers.serves(p.obstacles, p.finger_width) for p in pairs2)
        # the candidates were verified with the meshes: the ensemble is built and still open
        assert checkers.peek("ensemble") is not None and checkers.peek("spheres") is not None
        assert not checkers.ensemble.in_collision(pairs2[0].start.config[None], mode="any")[0]
    finally:
        checkers.close()
    assert checkers.peek("ensemble") is None


def _count_ensembles(monkeypatch) -> list:
    """Record every CollisionEnsemble built from now on (the real class, counted)."""
    from robot.collision.ensemble import CollisionEnsemble

    built, init = [], CollisionEnsemble.__init__

    def counting_init(self, *args, **kwargs):
        built.append(self)
        init(self, *args, **kwargs)

    monkeypatch.setattr(CollisionEnsemble, "__init__", counting_init)
    return built


def test_solver_builds_one_ensemble_per_scene_for_the_candidates_and_both_experts(monkeypatch):
    from datagen.solver import SolverState

    state = SolverState(_job())
    built = _count_ensembles(monkeypatch)
    head, _ = state.build_scene(0)
    assert head["ok"], head
    assert len(built) == 1  # the candidates' checks
    pair = state.pairs[0]
    shared = {}
    for expert in ("global", "hybrid"):
        header, _ = state.solve(0, pair.pair_index, expert, False)
        assert header["ok"]
        assert state.expert(expert)._last_scene.checks is state.checkers
        shared[expert] = header["shared_cpu_s"]
    assert len(built) == 1, "an expert built the scene's mesh ensemble again"
    # the Global expert checks its endpoints with the meshes: the ensemble's build is charged to it once
    assert shared["global"] >= state.handed["ensemble"] > 0
    again, _ = state.solve(0, pair.pair_index, "global", False)
    assert again["shared_cpu_s"] == 0.0
    first = state.checkers
    head, _ = state.build_scene(1)
    assert first.peek("ensemble") is None  # the old scene's pybullet bodies were released
    state.release_checkers()


@pytest.mark.parametrize("expert", ["global", "hybrid"])
def test_shared_checkers_give_the_outcomes_of_the_experts_own(expert):
    """Same trajectories and error codes whether the expert gets the candidates' checkers (the
    solver) or builds its own (a fresh expert on the same pair, as bench/experts.py runs it)."""
    from datagen.sharding import expert_rng
    from datagen.solver import SolverState
    from experts.registry import get_expert

    state = SolverState(_job(experts=expert))
    head, _ = state.build_scene(0)
    assert head["ok"], head
    pair = dataclasses.replace(state.pairs[0], finger_width=state.config.finger_width)
    state.solve(0, pair.pair_index, expert, False)
    shared = state.outcomes
    own = get_expert(expert, state.config.expert_config(expert)).solve_pair(
        pair, expert_rng(state.config.seed, 0, pair.pair_index, expert))
    assert state.expert(expert)._last_scene.checks is state.checkers
    for a, b in zip(shared, own):
        assert a.error_codes == b.error_codes and a.accepted == b.accepted
        assert (a.trajectory is None) == (b.trajectory is None)
        if a.trajectory is not None:
            assert np.array_equal(a.trajectory, b.trajectory)
    state.release_checkers()
