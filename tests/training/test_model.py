"""MotionPolicyNetwork and the plain-torch PointNet++ ops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.model import PAPER, TINY, MotionPolicyNetwork, PolicyConfig, policy_config
from training.pointnet2 import ball_query, farthest_point_sample


def test_paper_parameter_count():
    model = MotionPolicyNetwork()
    n = model.num_parameters()
    # SA 0.988 M + FC 16.797 M + config encoder 0.035 M + decoder 1.247 M = the paper's "19 million"
    assert n == 19_068_103
    assert 18.5e6 < n < 19.5e6
    assert model.config == PAPER


def _fps_reference(xyz: np.ndarray, npoint: int) -> list[int]:
    idx = [0]
    d = np.full(len(xyz), np.inf)
    for _ in range(npoint - 1):
        d = np.minimum(d, ((xyz - xyz[idx[-1]]) ** 2).sum(1))
        idx.append(int(np.argmax(d)))
    return idx


def _ball_reference(xyz: np.ndarray, centres: np.ndarray, r: float, k: int) -> np.ndarray:
    out = np.zeros((len(centres), k), dtype=np.int64)
    for i, c in enumerate(centres):
        hits = [j for j in range(len(xyz)) if ((xyz[j] - c) ** 2).sum() < r * r][:k]
        hits = hits + [hits[0]] * (k - len(hits)) if hits else [0] * k
        out[i] = hits
    return out


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "torch"])
def test_fps_and_ball_query_match_a_brute_force_reference(compiled):
    rng = np.random.default_rng(0)
    xyz = rng.random((2, 300, 3)).astype(np.float32)
    idx = farthest_point_sample(torch.from_numpy(xyz), 40, compiled=compiled)
    for b in range(2):
        assert idx[b].tolist() == _fps_reference(xyz[b].astype(np.float64), 40)
    centres = xyz[:, idx[0].numpy()]
    got = ball_query(torch.from_numpy(xyz), torch.from_numpy(centres), 0.15, 16, chunk_elems=3000, compiled=compiled)
    for b in range(2):
        assert np.array_equal(got[b].numpy(), _ball_reference(xyz[b], centres[b], 0.15, 16))
    # more neighbours asked than points exist, and a centre with none (padded with index 0)
    far = np.full((2, 1, 3), 9.0, dtype=np.float32)
    both = np.concatenate([centres[:, :3], far], axis=1)
    got = ball_query(torch.from_numpy(xyz[:, :20]), torch.from_numpy(both), 0.5, 32, compiled=compiled)
    for b in range(2):
        assert np.array_equal(got[b].numpy(), _ball_reference(xyz[b, :20], both[b], 0.5, 32))


def test_compiled_sampling_equals_the_torch_code_on_policy_sized_clouds():
    """The CPU's numba loops and the torch code (GPUs) pick the same indices on clouds of the
    policy's size (6,272 points, the paper's sa1 and the tiny model's radii)."""
    gen = torch.Generator().manual_seed(3)
    xyz = torch.rand(3, 6272, 3, generator=gen) * torch.tensor([1.2, 1.6, 0.9]) - 0.5
    for npoint, radius, nsample in ((512, 0.05, 128), (64, 0.05, 16), (128, 0.3, 128)):
        a = farthest_point_sample(xyz, npoint, compiled=True)
        assert torch.equal(a, farthest_point_sample(xyz, npoint, compiled=False))
        c = xyz[torch.arange(3)[:, None], a]
        assert torch.equal(ball_query(xyz, c, radius, nsample, compiled=True),
                           ball_query(xyz, c, radius, nsample, compiled=False))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.gpu
def test_fps_and_ball_query_same_on_gpu():
    xyz = torch.rand(3, 2000, 3)
    a = farthest_point_sample(xyz, 128)
    b = farthest_point_sample(xyz.cuda(), 128).cpu()
    assert torch.equal(a, b)
    c = xyz[torch.arange(3)[:, None], a]
    assert torch.equal(ball_query(xyz, c, 0.1, 32), ball_query(xyz.cuda(), c.cuda(), 0.1, 32).cpu())


def test_forward_shapes_and_validation():
    model = MotionPolicyNetwork(TINY)
    out = model(torch.rand(3, 1000, 4), torch.rand(3, 7) * 2 - 1)
    assert out.shape == (3, 7) and torch.all(torch.isfinite(out))
    with pytest.raises(ValueError, match="point_cloud"):
        model(torch.rand(3, 1000, 3), torch.rand(3, 7))
    with pytest.raises(ValueError, match="unknown model"):
        policy_config("huge")
    with pytest.raises(ValueError, match="sa2"):
        PolicyConfig(sa1=(16, 0.05, 8), sa2=(32, 0.3, 8))


def test_paper_model_forward_backward_on_cpu():
    model = MotionPolicyNetwork()
    out = model(torch.rand(1, 6272, 4), torch.zeros(1, 7))
    out.sum().backward()
    assert out.shape == (1, 7)
    assert all(p.grad is not None for p in model.parameters())
