"""The solver child killed at every stage, without Ray: while building a scene, while restarting,
and unable to start at all. Every attempted problem keeps its row, a scene is rebuilt on a fresh
child, and the message of a child that cannot start says what happened.

These drive the real `datagen.solver` child process (real scenes, real OMPL); the kills are real
SIGKILLs, sent at a fixed point by the TEST ONLY job field `debug_kill_scene_builds`.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from datagen.config import JobConfig
from datagen.exceptions import SolverProcessError
from datagen.tasks import SolverProcess, WorkItem, solve_items
from schemas.ids import problem_id

pytestmark = pytest.mark.slow

JOB = {
    "num_scenes": 2, "experts": "global", "seed": 11, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 2},
}
TIMING = {"plan_time_s", "total_time_s"}


def _config(**changes) -> dict:
    job = dict(JOB, **changes)
    return JobConfig.from_mapping(job).to_dict()


def _same_arrays(a, b) -> bool:
    """The scene record and every trajectory record of two ItemResults hold the same bytes."""
    records = [(a.scene, b.scene)] + list(zip(a.trajectories, b.trajectories))
    return len(a.trajectories) == len(b.trajectories) and all(
        x.tobytes() == y.tobytes() for ra, rb in records for x, y in zip(ra.to_arrays().values(), rb.to_arrays().values()))


def _strip(rows):
    return [{k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items() if k not in TIMING}
            for r in rows]


@pytest.fixture(scope="module")
def undisturbed():
    cfg = _config()
    with SolverProcess(cfg) as sp:
        return solve_items(sp, cfg, [WorkItem(0, 0, 4), WorkItem(1, 0, 4)])


def test_child_killed_during_scene_build_and_restart_loses_nothing(undisturbed):
    cfg = _config(debug_kill_scene_builds=[0])
    with SolverProcess(cfg) as sp:
        killed = solve_items(sp, cfg, [WorkItem(0, 0, 4), WorkItem(1, 0, 4)])
        assert sp.failed_starts == 1  # the replacement child was killed while starting, and retried
        assert sp.restarts == 1  # one kill: the build of scene 0
    assert [r.ok for r in killed] == [True, True]
    assert killed[0].scene_rebuilds == 1 and killed[0].crashes == 1
    assert killed[1].scene_rebuilds == 0
    ids = [row["problem_id"] for r in killed for row in r.rows]
    expected = [problem_id(11, s, p, d, "global") for s in (0, 1) for p in undisturbed[s].pair_indices
                for d in ("forward", "backward")]
    assert ids == expected and len(ids) == 8
    for a, b in zip(killed, undisturbed):  # the rebuilt scene gives the same problems and outcomes
        assert _strip(a.rows) == _strip(b.rows)
        assert _same_arrays(a, b)


def test_pair_ranges_merge_to_the_whole_scene(undisturbed):
    from datagen.assemble import merge_scene_parts

    cfg = _config()
    with SolverProcess(cfg) as sp:
        parts = solve_items(sp, cfg, [WorkItem(0, 2, 4), WorkItem(0, 0, 1), WorkItem(0, 1, 2)])
        assert sp.starts == 1 and sp.restarts == 0  # one warm child, the scene built once and reused
    merged = merge_scene_parts(parts, cfg)
    whole = undisturbed[0]
    assert _strip(merged.rows) == _strip(whole.rows)
    assert merged.trajectories and _same_arrays(merged, whole)


def test_part_without_a_scene_gets_worker_crash_rows(undisturbed):
    from datagen.assemble import merge_scene_parts

    from datagen.results import ItemResult

    cfg = _config()
    first = undisturbed[0]
    n_first = sum(1 for r in first.rows if r["pair_index"] == first.pair_indices[0])
    k = sum(1 for r in first.rows[:n_first] if r["accepted"])
    whole = dataclasses.replace(first, pair_lo=0, pair_hi=1, rows=first.rows[:n_first],
                                trajectories=first.trajectories[:k])
    lost = ItemResult(0, pair_lo=1, pair_hi=4, reason="scene_crash", crashes=3, scene_rebuilds=3)
    merged = merge_scene_parts([lost, whole], cfg)
    assert merged.ok and merged.crashes == 3 and len(merged.trajectories) == k
    tail = merged.rows[n_first:]
    assert [r["problem_id"] for r in tail] == [problem_id(11, 0, p, d, "global") for p in whole.pair_indices[1:]
                                               for d in ("forward", "backward")]
    assert all(r["error_codes"] == ["worker_crash"] and not r["accepted"] for r in tail)


def test_child_that_cannot_start_is_retried_then_named():
    cfg = _config()
    cfg["experts"] = "nope"  # the child's own config check fails: it exits 1 before answering init
    sp = SolverProcess(cfg)
    with pytest.raises(SolverProcessError, match=r"did not start in 3 attempts \(exit statuses \[1, 1, 1\]"):
        sp.start()
    assert sp.failed_starts == 3 and sp.proc is None
