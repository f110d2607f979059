"""Job sharding: scene split, shard assignment and seeds are functions of (seed, scene index)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from datagen.sharding import expert_rng, assign_shards, scene_split, split_uniform


def test_split_is_stable_and_follows_fractions():
    fr = (0.8, 0.1, 0.1)
    splits = [scene_split(3, i, fr) for i in range(5000)]
    assert splits == [scene_split(3, i, fr) for i in range(5000)]
    share = {s: splits.count(s) / len(splits) for s in ("train", "val", "test")}
    assert abs(share["train"] - 0.8) < 0.03 and abs(share["val"] - 0.1) < 0.02
    assert scene_split(3, 0, (0.0, 0.0, 1.0)) == "test"
    assert all(0.0 <= split_uniform(1, i) < 1.0 for i in range(100))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 300), per=st.integers(1, 40))
def test_every_scene_in_exactly_one_split_pure_shard(seed, n, per):
    plans = assign_shards(seed, n, (0.7, 0.2, 0.1), per)
    scenes = [i for p in plans for i in p.scene_indices]
    assert sorted(scenes) == list(range(n))
    for p in plans:
        assert p.shard_id.startswith(p.split + "-") and len(p.scene_indices) <= per
        assert all(scene_split(seed, i, (0.7, 0.2, 0.1)) == p.split for i in p.scene_indices)
    assert len({p.shard_id for p in plans}) == len(plans)
    # growing the job appends: full shards of the smaller job keep their scenes
    bigger = {p.shard_id: p.scene_indices for p in assign_shards(seed, n + 50, (0.7, 0.2, 0.1), per)}
    for p in plans:
        if len(p.scene_indices) == per:
            assert bigger[p.shard_id] == p.scene_indices


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(1, 300), per=st.integers(1, 40), first=st.integers(0, 50))
def test_small_first_shard_per_split_then_full_shards(seed, n, per, first):
    fr = (0.7, 0.2, 0.1)
    shards = assign_shards(seed, n, fr, per, first)
    assert sorted(i for p in shards for i in p.scene_indices) == list(range(n))
    for split in ("train", "val", "test"):
        sizes = [len(p.scene_indices) for p in sorted((p for p in shards if p.split == split),
                                                       key=lambda p: p.shard_id)]
        expect = [i for i in range(n) if scene_split(seed, i, fr) == split]
        want_first = min(first, per) if first else per
        if sizes:
            assert sizes[0] == min(want_first, len(expect)) and all(s == per for s in sizes[1:-1])
    if first in (0, per) or first > per:
        assert shards == assign_shards(seed, n, fr, per)  # 0 (and >= per): the layout without a small first shard


def test_first_shard_bounds():
    from datagen.sharding import shard_bounds

    assert shard_bounds(10, 4, 1) == [(0, 1), (1, 5), (5, 9), (9, 10)]
    assert shard_bounds(10, 4, 0) == [(0, 4), (4, 8), (8, 10)]
    assert shard_bounds(0, 4, 1) == [] and shard_bounds(1, 4, 2) == [(0, 1)]


def test_expert_rng_depends_on_every_part():
    draws = {(s, i, k, e): expert_rng(s, i, k, e).integers(2**62)
             for s in (0, 1) for i in (0, 1) for k in (0, 1) for e in ("global", "hybrid")}
    assert len(set(draws.values())) == len(draws)
    assert expert_rng(0, 1, 1, "global").integers(2**62) == draws[(0, 1, 1, "global")]
    assert np.array_equal(expert_rng(5, 5, 5, "hybrid").random(3), expert_rng(5, 5, 5, "hybrid").random(3))


@pytest.mark.parametrize("scenes,pairs,workers", [(1, 49, 2), (3, 49, 16), (100, 1, 2), (16_700, 49, 2560),
                                                  (2, 4, 64), (7, 5, 3), (1, 1, 8)])
def test_task_sizing_covers_every_pair_once_and_feeds_every_worker(scenes, pairs, workers):
    from datagen.sharding import TASKS_PER_WORKER, pairs_per_task, work_items

    per = pairs_per_task(scenes, pairs, workers)
    assert 1 <= per <= pairs
    items = work_items(range(scenes), pairs, per)
    covered = [(s, k) for s, lo, hi in items for k in range(lo, hi)]
    assert covered == [(s, k) for s in range(scenes) for k in range(pairs)]  # each pair once, in order
    if scenes >= TASKS_PER_WORKER * workers:
        assert per == pairs  # big jobs: one task a scene (its build paid once)
    else:  # small jobs: enough tasks to keep every worker busy, unless a scene has too few pairs
        assert len(items) >= min(scenes * pairs, TASKS_PER_WORKER * workers)
