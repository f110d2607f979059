"""Shared fixtures of the expert tests: problems of the paper config's scene mix."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def paper_job():
    """The job config of configs/paper.yaml."""
    from datagen.config import load_job_config

    return load_job_config(str(Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"))


@pytest.fixture(scope="module")
def paper_pair(paper_job):
    """paper_pair(scene_index, pair_index) -> (scene, pair): a pair of the paper mix (seed 4711, 2 pairs a scene)."""
    from scenes.generate import build_problems

    def pair_of(scene_index: int, pair_index: int):
        sc = paper_job.scenes
        scene, _, pairs = build_problems(4711, scene_index, sc.problem_mix(), sc.scene_configs(),
                                         sc.candidates_per_set, 2, candidate_config=sc.candidate_config())
        return scene, next(p for p in pairs if p.pair_index == pair_index)

    return pair_of
