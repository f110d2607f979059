"""The end of a job (datagen.tail): costs learned per scene type, longest predicted first over the
last queued tasks, one task per solver once the queue runs short, and the driver's queue keeping
every pair position exactly once whichever task it hands out."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from datagen.sharding import ShardAssignment, tail_pairs, work_items
from datagen.tail import LONGEST_FIRST_MAX, LONGEST_FIRST_TASKS, TaskCosts, longest_first, tail_depth

TYPES = ("cubby", "tabletop")


def _costs() -> TaskCosts:
    return TaskCosts(lambda scene_index: TYPES[scene_index % 2])


def test_costs_are_seconds_per_pair_position_by_scene_type():
    costs = _costs()
    assert costs.per_position("cubby") == 1.0  # nothing measured yet: every task alike
    costs.record("cubby", 0, 4, 2.0)
    costs.record("cubby", 4, 5, 1.0)
    costs.record("tabletop", 0, 2, 0.5)
    costs.record("tabletop", 3, 3, 9.0)  # an empty range teaches nothing
    costs.record(None, 0, 4, 9.0)  # nor a scene whose type is unknown
    assert costs.per_position("cubby") == pytest.approx(3.0 / 5)
    assert costs.per_position("tabletop") == pytest.approx(0.25)
    assert costs.per_position("dresser") == pytest.approx(3.5 / 7)  # unseen: the mean of all
    assert costs.predict([(0, 0, 2), (1, 0, 4)]) == pytest.approx(2 * 0.6 + 4 * 0.25)


def _task(scene: int, lo: int, hi: int) -> tuple:
    return (None, ((scene, lo, hi),), 1)


def test_longest_first_picks_the_most_predicted_work_only_at_the_end_of_the_queue():
    costs = _costs()
    costs.record("cubby", 0, 1, 0.8)
    costs.record("tabletop", 0, 1, 0.2)
    short = [_task(1, 0, 1), _task(0, 0, 1), _task(1, 0, 3), _task(0, 0, 1)]  # 0.2, 0.8, 0.6, 0.8
    assert longest_first(short, costs, solvers=2) == 1  # the first of the two longest
    long_queue = short * (LONGEST_FIRST_TASKS * 2)
    assert longest_first(long_queue, costs, solvers=2) == 0  # mid-job: queue order
    assert longest_first(long_queue, costs, solvers=8) == 1  # the same queue is short for 8 solvers
    huge = [_task(1, 0, 1)] * LONGEST_FIRST_MAX + [_task(0, 0, 5)]
    assert longest_first(huge, costs, solvers=10_000) == 0  # never compares more than the cap
    assert longest_first(short[:1], costs, solvers=2) == 0


def test_tail_depth_is_one_once_fewer_tasks_are_queued_than_prefetch_slots():
    assert tail_depth(100, 2, 2) == 2 and tail_depth(4, 2, 2) == 2
    assert tail_depth(3, 2, 2) == 1 and tail_depth(0, 2, 2) == 1
    assert tail_depth(2, 1, 3) == 1 and tail_depth(3, 1, 3) == 3
    assert tail_depth(5, 2, 3) == 1 and tail_depth(6, 2, 3) == 3


@pytest.mark.parametrize("seed", range(6))
def test_taking_any_queued_task_covers_every_pair_once_and_keeps_the_counts(seed):
    """The driver's queue handed out at random positions (longest first picks any) and cut by
    shrinking limits: every pair position exactly once, queued_pairs exact, pending = handed out."""
    from datagen.driver import _Work

    rng = np.random.default_rng(seed)
    shard = ShardAssignment("train-000000", "train", (2, 3, 5, 7))
    items = work_items(shard.scene_indices, 12, int(rng.integers(1, 13)))
    work = _Work(queue=deque(), pending={shard.shard_id: {(s, lo) for s, lo, _ in items}},
                 parts={shard.shard_id: {}}, by_id={shard.shard_id: shard})
    for it in items:
        work.push((shard, (tuple(it),), 1))
    taken = []
    while work.queue:
        index = int(rng.integers(0, len(work.queue)))
        before = list(work.queue)[index][1]
        (_, got, _), cut = work.take(tail_pairs(work.queued_pairs, 2), index)
        assert got[0][:2] == before[0][:2]  # the task at `index`, perhaps cut
        taken += [tuple(it) for it in got]
        assert work.queued_pairs == sum(hi - lo for _, its, _ in work.queue for _, lo, hi in its)
    covered = sorted((s, k) for s, lo, hi in taken for k in range(lo, hi))
    assert covered == [(s, k) for s in shard.scene_indices for k in range(12)]
    assert work.pending[shard.shard_id] == {(s, lo) for s, lo, _ in taken}


def test_the_driver_hands_out_the_longest_predicted_task_first_at_the_end():
    """_next_task on a short queue of round_robin scenes: the cubby scene (4x a tabletop's seconds
    per pair so far) goes first, counted in longest_first; the rest keep their order."""
    from datagen.config import demo_config
    from datagen.driver import JobSummary, _next_task, _scene_types, _Work

    config = demo_config()
    types = _scene_types(config)
    cubby = next(s for s in range(8) if types(s) == "cubby")
    tabletop = next(s for s in range(8) if types(s) == "tabletop")
    costs = TaskCosts(types)
    costs.record("cubby", 0, 1, 0.8)
    costs.record("tabletop", 0, 1, 0.2)
    shard = ShardAssignment("train-000000", "train", (tabletop, cubby))
    work = _Work(queue=deque(), pending={shard.shard_id: {(tabletop, 0), (cubby, 0)}}, parts={shard.shard_id: {}},
                 by_id={shard.shard_id: shard})
    work.push((shard, ((tabletop, 0, 1),), 1))
    work.push((shard, ((cubby, 0, 1),), 1))
    summary = JobSummary(output="x", shards_planned=1, shards_skipped=0)
    first = _next_task(work, config, 2, costs, summary)
    assert first[1] == ((cubby, 0, 1),) and summary.longest_first == 1
    assert _next_task(work, config, 2, costs, summary)[1] == ((tabletop, 0, 1),) and summary.longest_first == 1
