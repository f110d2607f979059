"""The pure sample-order math of training.sampling."""

from __future__ import annotations

import numpy as np
import pytest

from training import sampling


@pytest.mark.parametrize("window", [1, 7, 64, 1000])
def test_epoch_order_is_a_permutation(window):
    total = 937
    order = sampling.epoch_positions(np.arange(total), total, window, seed=1, epoch=2)
    assert sorted(order.tolist()) == list(range(total))
    again = sampling.epoch_positions(np.arange(total), total, window, seed=1, epoch=2)
    assert np.array_equal(order, again)
    if window > 1:
        other = sampling.epoch_positions(np.arange(total), total, window, seed=1, epoch=3)
        assert not np.array_equal(order, other)
        # the window bounds how far a sample moves
        assert np.all(np.abs(order - np.arange(total)) < window)


def test_locate_covers_every_shard_sample():
    sizes = np.array([3, 0, 5, 2]) * 4  # trajectories × T
    order = sampling.shard_order(4, seed=0, epoch=1)
    shard, row, t = sampling.locate(np.arange(sizes.sum()), sizes, order, timesteps=4)
    got = sorted(zip(shard.tolist(), row.tolist(), t.tolist()))
    want = sorted((s, r, k) for s in range(4) for r in range(sizes[s] // 4) for k in range(4))
    assert got == want


@pytest.mark.parametrize("ranks,workers,batch", [(1, 1, 4), (2, 2, 3), (3, 2, 5), (4, 3, 1)])
@pytest.mark.parametrize("offset", [0, 13])
def test_blocks_partition_the_epoch(ranks, workers, batch, offset):
    total = 101
    blocks = sampling.num_blocks(total, offset, batch, ranks, drop_last=False)
    seen = []
    for r in range(ranks):
        for w in range(workers):
            for g in sampling.worker_blocks(sampling.World(r, ranks, w, workers), blocks):
                a, b = sampling.block_range(int(g), offset, batch, total)
                seen.extend(range(a, b))
    assert sorted(seen) == list(range(offset, total))


def test_drop_last_keeps_ranks_in_lockstep():
    total, batch, ranks = 103, 4, 3
    blocks = sampling.num_blocks(total, 0, batch, ranks, drop_last=True)
    assert blocks % ranks == 0 and blocks * batch <= total
    per_rank = [len(sampling.worker_blocks(sampling.World(r, ranks, 0, 1), blocks)) for r in range(ranks)]
    assert len(set(per_rank)) == 1


def test_resume_offset_is_a_prefix():
    # after j batches on every rank, the consumed blocks are exactly the first j·R
    total, batch, ranks, workers = 200, 6, 2, 2
    blocks = sampling.num_blocks(total, 0, batch, ranks, drop_last=False)
    j = 5
    consumed = []
    for r in range(ranks):
        mine = []
        for w in range(workers):
            mine.extend(sampling.worker_blocks(sampling.World(r, ranks, w, workers), blocks).tolist())
        # DataLoader order: local step k comes from worker k % W
        local = sorted(mine)
        consumed.extend(local[:j])
    assert sorted(consumed) == list(range(j * ranks))
    assert sampling.resume_offset(0, j, batch, ranks, total) == j * ranks * batch


def test_noise_is_a_pure_function_with_the_right_spread():
    pid = np.arange(20000, dtype=np.int64) * 7919
    t = np.arange(20000) % 50
    a = sampling.noise(4, pid, t, 0.015)
    b = sampling.noise(4, pid, t, 0.015)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, sampling.noise(5, pid, t, 0.015))
    assert abs(a.std() - 0.015) < 0.0005 and abs(a.mean()) < 0.0005
    # joints are not correlated with one another
    c = np.corrcoef(a.T)
    assert np.all(np.abs(c - np.eye(7)) < 0.05)


def test_world_validates():
    with pytest.raises(ValueError, match="rank"):
        sampling.World(rank=2, world_size=2)
    with pytest.raises(ValueError, match="worker"):
        sampling.World(worker=1, num_workers=1)
