"""Fault tolerance on a real two-node Ray cluster (127.0.0.1): a node's workers SIGKILLed mid-job,
the driver SIGKILLed mid-job and resumed, and a hanging planner cut at its hard timeout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from schemas.arrays import SCENE_ARRAYS
from schemas.ids import problem_id
from schemas.reader import open_dataset
from tests.datagen.conftest import committed_shards, kill_after_commits, wait_committed

pytestmark = [pytest.mark.ray, pytest.mark.slow]

NUM_SCENES = 6
JOB = {
    "num_scenes": NUM_SCENES, "experts": "global", "seed": 11, "scenes_per_shard": 1,
    "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 1, "max_pairs": 1},
    "split": {"train": 0.6, "val": 0.2, "test": 0.2},
    "ray": {"max_retries": 3},
}
ROW_KEYS = ["problem_id", "scene_id", "scene_index", "pair_index", "scene_type", "problem_type", "expert",
            "direction", "split", "shard", "scene_row"]


def _write_config(path, **changes):
    job = json.loads(json.dumps(JOB))
    job.update(changes)
    path.write_text(yaml.safe_dump(job))
    return str(path)


def _driver(config: str, out, address: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mpigen", "generate", "--config", config, "--out", str(out),
                             "--address", address, "--no-progress", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _rows(out):
    t = pq.read_table(out / "index.parquet")
    return t.select(ROW_KEYS).to_pylist(), t


def _check_exactly_once(out):
    ds = open_dataset(out)
    rows, table = _rows(out)
    ids = [r["problem_id"] for r in rows]
    assert len(ids) == len(set(ids))
    failed = {s for e in ds.shards() for s, _ in e.info["failed_scenes"]}
    scenes = sorted(i for e in ds.shards() for i in e.info["scene_indices"])
    assert scenes == list(range(NUM_SCENES))
    expected = {problem_id(JOB["seed"], i, 0, d, "global") for i in range(NUM_SCENES) if i not in failed
                for d in ("forward", "backward")}
    assert set(ids) == expected
    return ds, rows


@pytest.fixture(scope="module")
def uninterrupted(ray_cluster, tmp_path_factory):
    """A job during which the second node's workers are SIGKILLed; it must still finish exactly once."""
    tmp = tmp_path_factory.mktemp("nodekill")
    out = tmp / "ds"
    proc = _driver(_write_config(tmp / "job.yaml"), out, ray_cluster.address)
    try:
        wait_committed(proc, lambda: committed_shards(out), 1)
        deadline = time.monotonic() + 60
        victims = []
        while not victims and proc.poll() is None and time.monotonic() < deadline:
            victims = [p for p in ray_cluster.worker_node_task_pids()]
            time.sleep(0.1)
        for pid in victims:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        output, _ = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, output
    return out, len(victims), output


def test_node_workers_killed_job_completes_exactly_once(uninterrupted):
    out, killed, output = uninterrupted
    assert killed >= 1, "the second node ran no task to kill"
    ds, _ = _check_exactly_once(out)
    from datagen.validate import validate_dataset

    report = validate_dataset(out, sample=2)
    assert report.ok, [str(f) for f in report.findings]


def test_driver_killed_then_resume_equals_uninterrupted(ray_cluster, uninterrupted, tmp_path):
    ref_out = uninterrupted[0]
    out = tmp_path / "ds"
    config = _write_config(tmp_path / "job.yaml")
    proc = _driver(config, out, ray_cluster.address)
    kill_after_commits(proc, lambda: committed_shards(out))
    before = {e["id"]: e for e in json.loads((out / "manifest.json").read_text())["shards"]}
    assert 1 <= len(before) < NUM_SCENES, "the driver finished before it was killed"
    resumed = _driver(config, out, ray_cluster.address, "--resume")
    output, _ = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, output
    assert "resuming" in output
    after = {e["id"]: e for e in json.loads((out / "manifest.json").read_text())["shards"]}
    for sid, entry in before.items():  # committed shards were not redone
        assert after[sid] == entry
    _check_exactly_once(out)
    rows, _ = _rows(out)
    ref_rows, _ = _rows(ref_out)
    assert rows == ref_rows  # same problems, same rows, same shards, same order
    a, b = open_dataset(out), open_dataset(ref_out)
    for e in a.shards():
        sa, sb = a.open_shard(e.id), b.open_shard(e.id)
        for spec in SCENE_ARRAYS:  # scenes are a pure function of (seed, scene index)
            np.testing.assert_array_equal(sa.read(spec.name), sb.read(spec.name), err_msg=f"{e.id}/{spec.name}")


def test_hanging_planner_is_cut_at_timeout(ray_cluster, tmp_path):
    hang = problem_id(JOB["seed"], 0, 0, "forward", "global")
    config = _write_config(tmp_path / "job.yaml", num_scenes=2, problem_timeout_s=2.0,
                           debug_hang_problem_ids=[hang])
    t0 = time.monotonic()
    proc = _driver(config, tmp_path / "ds", ray_cluster.address)
    output, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, output
    assert time.monotonic() - t0 < 200
    rows = {r["problem_id"]: r for r in pq.read_table(tmp_path / "ds" / "index.parquet").to_pylist()}
    for d in ("forward", "backward"):
        r = rows[problem_id(JOB["seed"], 0, 0, d, "global")]
        assert r["error_codes"] == ["timeout"] and not r["accepted"] and r["row"] == -1
        assert 3.5 <= r["total_time_s"] < 30.0  # 2 x problem_timeout_s for the pair
    other = [r for r in rows.values() if r["scene_index"] == 1]
    assert len(other) == 2 and all("timeout" not in r["error_codes"] for r in other)


def test_solver_killed_during_scene_build_loses_nothing(ray_cluster, uninterrupted, tmp_path):
    """Issue 12 item 2: the solver child SIGKILLed while building scenes 0 and 3, and its replacement
    SIGKILLed while starting: the scenes are rebuilt on fresh children, every problem keeps its row
    and the dataset equals an undisturbed run's, row by row."""
    out = tmp_path / "ds"
    proc = _driver(_write_config(tmp_path / "job.yaml", debug_kill_scene_builds=[0, 3]), out, ray_cluster.address)
    output, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, output
    assert "scene 0: its solver process died while building it 1 time(s); rebuilt on a fresh one" in output
    assert "scene 3: its solver process died while building it" in output
    ds, rows = _check_exactly_once(out)
    assert not [s for e in ds.shards() for s, why in e.info["failed_scenes"] if why in ("scene_crash", "")]
    assert sum(e.info["crashes"] for e in ds.shards()) >= 2
    ref_rows, _ = _rows(uninterrupted[0])
    assert rows == ref_rows
