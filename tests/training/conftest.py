"""Fixtures of the training tests: tiny datasets written through the real schemas writer."""

from __future__ import annotations

import pytest

from training.synthetic import write_synthetic_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> str:
    """3 shards × 2 scenes × 3 problems = 18 trajectories = 900 (trajectory, timestep) samples."""
    path = tmp_path_factory.mktemp("training") / "ds"
    return write_synthetic_dataset(path, shards=3, scenes_per_shard=2, problems_per_scene=3, seed=3)


@pytest.fixture(scope="session")
def one_problem_dataset(tmp_path_factory) -> str:
    """1 shard × 1 scene × 2 problems = 100 samples (the overfitting test)."""
    path = tmp_path_factory.mktemp("training") / "ds1"
    return write_synthetic_dataset(path, shards=1, scenes_per_shard=1, problems_per_scene=2, seed=5,
                                   max_cuboids=3, max_cylinders=1)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread: on a shared, loaded machine OpenMP spin-waiting makes 2 threads ~50x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
