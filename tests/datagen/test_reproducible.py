"""Bit-for-bit reproducible generation: the same job config and seed give the same trajectory arrays.

A tiny job (both experts, three scene types) runs on a real two-node Ray cluster (127.0.0.1) twice:
once uninterrupted, once with the driver SIGKILLed after its first commit and then `--resume`d. The
experts stop on planner iterations (``termination="iterations"``), not on the wall clock, so every
index row (timing columns aside) and every trajectory-axis array of every shard are identical,
whichever node and worker process solved what, and whatever those processes had solved before.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from schemas.arrays import SCENE_ARRAYS, TRAJECTORY_ARRAYS
from schemas.reader import open_dataset
from tests.datagen.conftest import committed_shards, kill_after_commits
from tests.datagen.dataset_diff import differences

pytestmark = [pytest.mark.ray, pytest.mark.slow]

JOB = {
    "num_scenes": 3, "experts": "both", "seed": 23, "scenes_per_shard": 1, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 1, "max_pairs": 1},
    "split": {"train": 0.6, "val": 0.2, "test": 0.2},
}
TIMING = {"plan_time_s", "total_time_s"}


def _driver(config, out, address, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mpigen", "generate", "--config", str(config), "--out", str(out),
                             "--address", address, "--no-progress", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _rows(out) -> list[dict]:
    """Index rows without the timing columns; NaN (metrics of a row without a trajectory) as "nan"."""
    table = pq.read_table(out / "index.parquet")
    rows = table.select([c for c in table.column_names if c not in TIMING]).to_pylist()
    return [{k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()} for r in rows]


@pytest.fixture(scope="module")
def two_runs(ray_cluster, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("repro")
    config = tmp / "job.yaml"
    config.write_text(yaml.safe_dump(JOB))
    a, b = tmp / "a", tmp / "b"
    proc = _driver(config, a, ray_cluster.address)
    output, _ = proc.communicate(timeout=400)
    assert proc.returncode == 0, output
    proc = _driver(config, b, ray_cluster.address)
    killed_at = kill_after_commits(proc, lambda: committed_shards(b))
    resumed = _driver(config, b, ray_cluster.address, "--resume")
    output, _ = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, output
    return a, b, killed_at


def test_resumed_run_has_the_same_rows_and_trajectory_arrays(two_runs):
    a, b, killed_at = two_runs
    rows_a, rows_b = _rows(a), _rows(b)
    assert rows_a and len({r["problem_id"] for r in rows_a}) == len(rows_a)
    timeouts = [r["problem_id"] for r in rows_a + rows_b if "timeout" in (r.get("error_codes") or [])]
    assert not timeouts, f"a 60 s hard timeout fired ({timeouts}); only timeout rows may differ"
    assert any(r["accepted"] for r in rows_a), "nothing accepted: the comparison would be vacuous"
    assert {r["expert"] for r in rows_a if r["accepted"]} == {"global", "hybrid"}
    assert rows_a == rows_b  # same problem ids, outcomes, metrics, shards and order
    assert differences(a, b) == []  # every array's bytes and every index column (per shard and index.parquet)
    da, db = open_dataset(a), open_dataset(b)
    assert sorted(e.id for e in da.shards()) == sorted(e.id for e in db.shards())
    assert 1 <= killed_at < len(da.shards()), "the driver finished before it was killed"
    compared = 0
    for e in da.shards():
        sa, sb = da.open_shard(e.id), db.open_shard(e.id)
        for spec in (*TRAJECTORY_ARRAYS, *SCENE_ARRAYS):
            if not sa.has(spec.name):
                assert not sb.has(spec.name), f"{e.id}/{spec.name}"
                continue
            x, y = sa.read(spec.name), sb.read(spec.name)
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{e.id}/{spec.name}"
        compared += sa.read("trajectories").shape[0]
    assert compared == sum(r["accepted"] for r in rows_a)
