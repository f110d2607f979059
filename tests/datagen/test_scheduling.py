"""Job scheduling for throughput (issue 11): the tail rule cuts queued tasks as the queue drains,
the driver's local solver works from before Ray has started (in place of one solver actor), and
neither changes a byte of the dataset."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import deque

import numpy as np
import pytest
import yaml

from core.local_ray import process_cmdline
from datagen.config import JobConfig
from datagen.sharding import ShardAssignment, tail_pairs, work_items


def test_tail_pairs_leaves_big_queues_whole_and_shrinks_to_one_pair():
    assert tail_pairs(10_000, 2) == 2_500  # far above any task: nothing is cut
    assert tail_pairs(49, 2) == 13
    assert tail_pairs(3, 2) == 1 and tail_pairs(0, 2) == 1 and tail_pairs(1, 64) == 1
    sizes = [tail_pairs(q, 4) for q in range(200, 0, -1)]
    assert sizes == sorted(sizes, reverse=True)  # never grows as the queue drains


def _work(shard: ShardAssignment, pairs: int, per_task: int):
    from datagen.driver import _Work

    items = work_items(shard.scene_indices, pairs, per_task)
    work = _Work(queue=deque(), pending={shard.shard_id: {(s, lo) for s, lo, _ in items}},
                 parts={shard.shard_id: {}}, by_id={shard.shard_id: shard})
    for it in items:
        work.push((shard, (tuple(it),), 1))
    return work, items


@pytest.mark.parametrize("seed", range(6))
def test_cut_tasks_cover_every_pair_once_and_their_ranges_are_pending(seed):
    """Tasks taken with shrinking limits (the tail rule, or any) cover every pair position exactly
    once, in order, and the pending set names exactly the ranges handed out."""
    rng = np.random.default_rng(seed)
    shard = ShardAssignment("train-000000", "train", (3, 5, 8))
    work, _ = _work(shard, pairs=49, per_task=int(rng.integers(1, 50)))
    taken, cuts = [], 0
    while work.queue:
        limit = int(rng.choice([tail_pairs(work.queued_pairs, 2), int(rng.integers(1, 60))]))
        (_, items, tries), cut = work.take(limit)
        cuts += cut
        assert tries == 1 and 1 <= sum(hi - lo for _, lo, hi in items) <= limit
        taken += [tuple(it) for it in items]
        assert work.queued_pairs == sum(hi - lo for _, its, _ in work.queue for _, lo, hi in its)
    covered = sorted((s, k) for s, lo, hi in taken for k in range(lo, hi))
    assert covered == [(s, k) for s in (3, 5, 8) for k in range(49)]
    assert work.pending[shard.shard_id] == {(s, lo) for s, lo, _ in taken}
    assert cuts > 0


def test_whole_scene_tasks_are_cut_by_scenes_first():
    from datagen.driver import _Work

    shard = ShardAssignment("train-000000", "train", (0, 1, 2, 3))
    items = tuple(work_items(shard.scene_indices, 3, 3))
    work = _Work(queue=deque(), pending={shard.shard_id: {(s, lo) for s, lo, _ in items}}, parts={})
    work.push((shard, items, 1))
    (_, head, _), cut = work.take(7)
    assert cut and head == items[:2] and work.queue[0][1] == items[2:] and work.queued_pairs == 6


def test_the_queued_ranges_of_a_rejected_scene_are_resolved_without_running():
    """A scene split into pair ranges that comes back rejected: its queued ranges are answered at
    once (a rejection is a pure function of the seed and scene index), the other scenes' stay
    queued, the shard's pending set empties for it, and the scene merges to what running every range
    gives (no rows, the same reason)."""
    import dataclasses

    from datagen.assemble import merge_scene_parts
    from datagen.driver import _resolve_known, _Work
    from datagen.results import ItemResult

    shard = ShardAssignment("train-000000", "train", (3, 4))
    items = work_items(shard.scene_indices, 6, 2)  # 3 ranges a scene
    work = _Work(queue=deque(), pending={shard.shard_id: {(s, lo) for s, lo, _ in items}}, parts={shard.shard_id: {}})
    for it in items:
        work.push((shard, (tuple(it),), 1))
    first, _ = work.take()
    found = ItemResult(3, 0, 2, reason="scene_rejected:too_few_candidates", scene_type="cubby", build_s=1.5,
                       build_cpu_s=1.4)
    copies = _resolve_known(work, [found])
    assert first[1] == ((3, 0, 2),)
    assert [(c.scene_index, c.pair_lo, c.pair_hi) for c in copies] == [(3, 2, 4), (3, 4, 6)]
    assert all(c.reason == found.reason and c.scene_type == "cubby" and c.build_cpu_s == 0 for c in copies)
    assert [t[1] for t in work.queue] == [((4, 0, 2),), ((4, 2, 4),), ((4, 4, 6),)] and work.queued_pairs == 6
    assert _resolve_known(work, [ItemResult(4, 0, 2, reason="scene_crash")]) == []  # a crash is not deterministic
    cfg = JobConfig(num_scenes=5).to_dict()
    run_all = [dataclasses.replace(found, pair_lo=lo, pair_hi=hi) for lo, hi in ((2, 4), (4, 6))]
    facts = ("ok", "reason", "scene_type", "scene", "rows", "trajectories", "timeouts", "crashes", "scene_rebuilds")
    merged, ran = merge_scene_parts([*copies, found], cfg), merge_scene_parts([found, *run_all], cfg)
    assert [getattr(merged, k) for k in facts] == [getattr(ran, k) for k in facts]
    assert not merged.ok and merged.rows == [] and merged.reason == found.reason


def test_queued_positions_past_a_built_scenes_last_pair_are_resolved_without_running():
    """A scene asked for 8 pairs comes back built with 5: the queued ranges past its fifth pair are
    answered at once (no rows), the one straddling it is cut to [4, 5), another scene's stay; the
    merge equals what running every range gives (a range past the pairs has no rows)."""
    import dataclasses

    from datagen.assemble import merge_scene_parts
    from datagen.driver import _resolve_known, _Work
    from datagen.results import ItemResult

    shard = ShardAssignment("train-000000", "train", (3, 4))
    items = work_items(shard.scene_indices, 8, 2)  # 4 ranges a scene: [0,2) [2,4) [4,6) [6,8)
    work = _Work(queue=deque(), pending={shard.shard_id: {(s, lo) for s, lo, _ in items}}, parts={shard.shard_id: {}})
    for it in items:
        work.push((shard, (tuple(it),), 1))
    first, _ = work.take()
    row = {"accepted": True, "problem_id": 1}
    found = ItemResult(3, 0, 2, scene_type="cubby", problem_type="task", pair_indices=(0, 1, 2, 3, 4),
                       rows=[row, row], build_s=0.2, build_cpu_s=0.2, solve_s=1.0, solve_cpu_s=1.0)
    copies = _resolve_known(work, [found])
    assert [(c.scene_index, c.pair_lo, c.pair_hi) for c in copies] == [(3, 5, 6), (3, 6, 8)]
    assert all(c.ok and c.rows == [] and c.trajectories == [] and c.solve_cpu_s == 0 and c.pair_indices == found.pair_indices
               for c in copies)
    assert [t[1] for t in work.queue] == [((3, 2, 4),), ((3, 4, 5),), ((4, 0, 2),), ((4, 2, 4),), ((4, 4, 6),), ((4, 6, 8),)]
    assert work.queued_pairs == 2 + 1 + 8
    assert _resolve_known(work, [dataclasses.replace(found, pair_indices=tuple(range(8)))]) == []  # a full scene
    cfg = JobConfig(num_scenes=5).to_dict()
    ran = [found, dataclasses.replace(found, pair_lo=2, pair_hi=4), dataclasses.replace(found, pair_lo=4, pair_hi=5),
           dataclasses.replace(found, pair_lo=5, pair_hi=6, rows=[]), dataclasses.replace(found, pair_lo=6, pair_hi=8, rows=[])]
    resolved = [*ran[:3], *copies]
    facts = ("ok", "reason", "scene_type", "problem_type", "pair_indices", "rows", "trajectories", "pair_lo", "pair_hi")
    a, b = merge_scene_parts(resolved, cfg), merge_scene_parts(ran, cfg)
    assert [getattr(a, k) for k in facts] == [getattr(b, k) for k in facts] and len(a.rows) == 6


JOB = {
    "num_scenes": 1, "experts": "both", "seed": 7, "scenes_per_shard": 1, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 4},
    "expert_configs": {"global": {"time_limit_s": 60.0}, "hybrid": {"time_limit_s": 60.0}},
    "split": {"train": 1.0, "val": 0.0, "test": 0.0},
}


def _generate(tmp, name: str, ray: dict) -> dict:
    config = tmp / f"{name}.yaml"
    config.write_text(yaml.safe_dump(dict(JOB, ray={"include_dashboard": False, "num_cpus": 2, **ray})))
    r = subprocess.run([sys.executable, "-m", "mpigen", "generate", "--config", str(config), "--out",
                        str(tmp / name), "--no-progress", "--summary-json", str(tmp / f"{name}.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((tmp / f"{name}.json").read_text())


@pytest.mark.ray
@pytest.mark.slow
def test_cut_tasks_and_the_local_solver_give_the_same_dataset(tmp_path):
    """One task a scene on the actors only, each spawning its own solver, against the same scenes cut
    into pair ranges by the tail rule and partly solved by the driver's local solver, every solver
    forked from the job's zygote: every array and index column equal."""
    from tests.datagen.dataset_diff import differences

    on = _generate(tmp_path, "on", {"pairs_per_task": 4})
    off = _generate(tmp_path, "off", {"pairs_per_task": 4, "split_tail": False, "local_solver": False,
                                      "solver_zygote": False})
    assert on["task_splits"] > 0 and on["local_tasks"] > 0 and on["phases"]["local_solve_s"] > 0
    assert on["forked_solvers"] == 2 and on["phases"]["zygote_warmup_s"] > 0  # the local solver's and the actor's
    assert off["task_splits"] == 0 and off["local_tasks"] == 0 and off["longest_first"] == 0
    assert off["forked_solvers"] == 0 and "zygote_warmup_s" not in off["phases"]
    assert on["problems"] == off["problems"] == 16
    assert differences(tmp_path / "on", tmp_path / "off") == []


def _solver_children() -> list[int]:
    from tests.datagen.conftest import descendants

    import os

    return [p for p in descendants(os.getpid()) if "datagen.solver" in process_cmdline(p)]


def test_local_solver_closed_mid_solve_stops_at_once_and_leaves_no_child():
    """close() while the child hangs in a solve (a C call that never returns): the child is killed,
    no replacement starts, the thread ends, the unfinished task is dropped."""
    from schemas.ids import problem_id

    from datagen.local_solver import LocalSolver

    job = JobConfig.from_mapping(dict(JOB, debug_hang_problem_ids=[
        problem_id(7, 0, k, "forward", e) for k in range(4) for e in ("global", "hybrid")])).to_dict()
    local = LocalSolver(job)
    assert local.can_take()  # a task may wait behind the warm-up
    local.warm.result(timeout=300)
    shard = ShardAssignment("train-000000", "train", (0,))
    local.submit((shard, ((0, 0, 1),), 1))
    local.submit((shard, ((0, 1, 2),), 1))  # queued behind the first in its thread
    assert not local.can_take()  # two held
    time.sleep(3.0)  # the scene is built, the solve hangs
    assert local.busy and local.collect() == ([], []) and len(_solver_children()) == 1
    t0 = time.monotonic()
    local.close()
    assert time.monotonic() - t0 < 30
    assert _solver_children() == [] and local.sp.proc is None and local.tasks == 0


def test_local_solver_whose_child_cannot_start_fails_and_is_closed():
    """A child that exits before answering `init` (3 tries): the local solver reports failed, takes
    no task and closes cleanly (the driver then gives its place to one more actor)."""
    from datagen.local_solver import LocalSolver

    job = JobConfig.from_mapping(JOB).to_dict()
    job["experts"] = "nope"  # the child's own config check fails: it exits 1 before answering init
    local = LocalSolver(job)
    local.warm.exception(timeout=120)
    assert not local.can_take() and local.failed and not local.busy
    local.close()
    assert _solver_children() == []


def test_local_solver_gives_back_the_tasks_it_took_before_its_warm_up_failed():
    """Tasks handed over while the child warms up (before ray.init): a failed warm-up returns them
    all, unsolved and in order, from `collect` (the driver queues them for the actors)."""
    from datagen.local_solver import LocalSolver

    job = JobConfig.from_mapping(JOB).to_dict()
    job["experts"] = "nope"  # the child exits 1 before answering init
    local = LocalSolver(job)
    shard = ShardAssignment("train-000000", "train", (0, 1))
    tasks = [(shard, ((0, 0, 1),), 1), (shard, ((1, 0, 1),), 1)]
    for task in tasks:
        assert local.can_take()
        local.submit(task)
    assert not local.can_take()  # two held
    local.warm.exception(timeout=120)
    deadline = time.monotonic() + 60
    done, back = local.collect()
    while not back and time.monotonic() < deadline:
        time.sleep(0.05)
        done, back = local.collect()
    assert done == [] and back == tasks and local.failed and local.closed and not local.busy
    assert local.collect() == ([], []) and local.tasks == 0 and _solver_children() == []


def test_local_solver_give_back_returns_held_tasks_and_closes():
    """The cluster came up with fewer than 2 workers: `give_back` returns what the local solver
    holds (solved or not) and leaves no child."""
    from datagen.local_solver import LocalSolver

    local = LocalSolver(JobConfig.from_mapping(JOB).to_dict())
    shard = ShardAssignment("train-000000", "train", (0,))
    task = (shard, ((0, 0, 1),), 1)
    local.submit(task)
    assert local.busy
    assert local.give_back() == [task]
    assert local.closed and not local.busy and not local.can_take() and _solver_children() == []


def test_local_solver_only_on_an_in_process_local_cluster_of_two_workers_or_more():
    from datagen.local_solver import local_workers, start_local_solver

    def config(**ray):
        return JobConfig.from_mapping(dict(JOB, ray=ray))

    assert config().ray.local_solver and config().ray.split_tail  # both on by default
    assert start_local_solver(config(num_cpus=2), "127.0.0.1:6379") is None  # joining a cluster: never
    assert start_local_solver(config(num_cpus=2), "auto") is None
    assert start_local_solver(config(num_cpus=2, local_solver=False), None) is None
    assert start_local_solver(config(num_cpus=1), None) is None  # one worker: an actor
    assert start_local_solver(config(num_cpus=8, num_workers=1), None) is None
    assert local_workers(config(num_cpus=4)) == 4 and local_workers(config(num_cpus=4, cpus_per_task=2.0)) == 2


@pytest.mark.parametrize("field", ["split_tail", "local_solver", "lean_local", "solver_zygote"])
def test_scheduling_switches_must_be_booleans(field):
    from datagen.config import JobConfigError

    with pytest.raises(JobConfigError, match=f"ray.{field}: must be true or false"):
        JobConfig.from_mapping(dict(JOB, ray={field: "yes"}))


def test_local_solver_wait_returns_when_its_oldest_task_is_done():
    """The driver's loop waits on the local solver when no actor has work: `wait` returns at once
    when it holds nothing, and as soon as its oldest task is done (not at a poll interval)."""
    from datagen.local_solver import LocalSolver

    local = LocalSolver(JobConfig.from_mapping(JOB).to_dict())
    try:
        t0 = time.monotonic()
        local.wait(timeout=5.0)
        assert time.monotonic() - t0 < 0.5  # holds nothing
        local.warm.result(timeout=300)
        local.submit((ShardAssignment("train-000000", "train", (0,)), ((0, 0, 1),), 1))
        t0 = time.monotonic()
        local.wait(timeout=300.0)  # woken by the task's end, not by the timeout
        assert local.out[0][1].done() and time.monotonic() - t0 < 300.0
        done, back = local.collect()
        assert back == [] and len(done) == 1 and done[0][1][0].rows
    finally:
        local.close()
