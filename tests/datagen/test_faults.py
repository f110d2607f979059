"""Faults on a real dataset (a small job on an in-process local Ray): a second writer is refused while
the first runs; validate reports truncated chunks, deleted shard folders, missing files and bit
flips in index.parquet as FAIL lines (default --sample 8, never a crash); `validate --repair` and
`generate --resume` regenerate a damaged shard, reproducibly."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from datagen.lease import LEASE_PATH
from datagen.validate import validate_dataset
from mpigen.cli import _run
from schemas.arrays import SCENE_ARRAYS
from schemas.reader import open_dataset

pytestmark = [pytest.mark.ray, pytest.mark.slow]

JOB = {
    "num_scenes": 3, "experts": "global", "seed": 21, "scenes_per_shard": 1, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 1, "max_pairs": 1},
    "split": {"train": 1.0, "val": 0.0, "test": 0.0},
    "ray": {"include_dashboard": False, "num_cpus": 2},
}
ROW_KEYS = ["problem_id", "scene_id", "scene_index", "pair_index", "scene_type", "problem_type", "expert",
            "direction", "split", "shard", "scene_row", "accepted", "row"]


def _generate(config, out, *extra) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mpigen", "generate", "--config", str(config), "--out", str(out),
                             "--no-progress", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    config = tmp / "job.yaml"
    config.write_text(yaml.safe_dump(JOB))
    out = tmp / "ds"
    first = _generate(config, out)
    refusals = []
    try:
        deadline = time.monotonic() + 120
        while not (out / LEASE_PATH).exists():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.1)
        for extra in ((), ("--resume",)):  # two writers at once: the second is refused
            t0 = time.monotonic()
            second = _generate(config, out, *extra)
            _, err = second.communicate(timeout=120)
            refusals.append((second.returncode, err, time.monotonic() - t0))
        stdout, stderr = first.communicate(timeout=600)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, stdout + stderr
    return out, config, refusals


def _copy(dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(dataset[0], out)
    return out


def _entry_with_trajectories(out):
    m = json.loads((out / "manifest.json").read_text())
    return next(e for e in m["shards"] if e["num_trajectories"] > 0)


def _rows(out):
    return pq.read_table(out / "index.parquet").select(ROW_KEYS).to_pylist()


def test_second_writer_refused_while_the_first_runs(dataset):
    out, _, refusals = dataset
    for code, err, seconds in refusals:
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "is being written by pid" in lines[0], err
        assert "Ray dashboard" not in err
    assert not (out / LEASE_PATH).exists()  # released at the end
    report = validate_dataset(out, sample=8)
    assert report.ok, [str(f) for f in report.findings]
    ds = open_dataset(out)
    assert ds.manifest.index_covers_shards() and len(ds.shards()) == JOB["num_scenes"]


def test_truncated_chunk_with_the_default_sample(dataset, tmp_path, capsys):
    out = _copy(dataset, tmp_path)
    e = _entry_with_trajectories(out)
    chunk = out / e["path"] / "trajectories" / "c" / "0" / "0" / "0"
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    assert _run(["validate", str(out)]) == 1  # --sample 8
    text = capsys.readouterr().out
    assert f"FAIL {e['path']}/trajectories/c/0/0/0: checksum mismatch" in text
    assert f"FAIL {e['path']}/trajectories chunk 0" in text
    assert f"not re-verified: 1 damaged shard(s) ({e['id']})" in text
    assert text.strip().splitlines()[-1].startswith("INVALID")


def test_deleted_shard_folder_and_missing_files(dataset, tmp_path, capsys):
    out = _copy(dataset, tmp_path)
    m = json.loads((out / "manifest.json").read_text())
    a, b, c = m["shards"]
    shutil.rmtree(out / a["path"])
    (out / b["index_path"]).unlink()
    (out / c["path"] / "problem_id" / "zarr.json").unlink()
    assert _run(["validate", str(out)]) == 1
    text = capsys.readouterr().out
    assert f"FAIL {a['path']}: shard {a['id']} is in the manifest but its folder is missing" in text
    assert f"FAIL {b['index_path']}: missing (listed in the manifest)" in text
    assert f"FAIL {c['path']}/problem_id/zarr.json: missing (listed in the manifest)" in text
    assert "Traceback" not in text


def test_every_bit_flip_in_index_parquet_fails(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    path = out / "index.parquet"
    raw = path.read_bytes()
    positions = np.linspace(0, len(raw) * 8 - 1, 61).astype(int)
    for bit in positions:
        bad = bytearray(raw)
        bad[bit // 8] ^= 1 << (bit % 8)
        path.write_bytes(bytes(bad))
        report = validate_dataset(out, sample=0)
        assert any(f.where == "index.parquet" and "checksum mismatch" in f.message for f in report.findings), bit
    path.write_bytes(raw)
    assert validate_dataset(out, sample=0).ok


def test_flipped_accepted_values_fail(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    path = out / "index.parquet"
    t = pq.read_table(path)
    flipped = t.set_column(t.schema.get_field_index("accepted"), "accepted",
                           pa.array([not v for v in t["accepted"].to_pylist()]))
    pq.write_table(flipped, path)  # a valid Parquet file, wrong values
    report = validate_dataset(out, sample=0)
    assert not report.ok
    assert any(f.where == "index.parquet" and "checksum mismatch" in f.message for f in report.findings)


def test_validate_repair_regenerates_reproducibly(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    e = _entry_with_trajectories(out)
    chunk = out / e["path"] / "trajectories" / "c" / "0" / "0" / "0"
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0x10
    chunk.write_bytes(bytes(raw))
    r = subprocess.run([sys.executable, "-m", "mpigen", "validate", str(out), "--sample", "2", "--repair"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"shard {e['id']} is damaged" in r.stderr and "regenerated 1 shard(s)" in r.stderr
    assert r.stdout.strip().endswith("OK")
    _same_as_original(dataset[0], out)


def test_resume_regenerates_a_damaged_committed_shard(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    e = _entry_with_trajectories(out)
    (out / e["path"] / "trajectories" / "c" / "0" / "0" / "0").unlink()
    p = _generate(dataset[1], out, "--resume")
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stdout + stderr
    assert f"shard {e['id']} is damaged" in stderr and "resuming: 2 of 3 shards already committed" in stderr
    report = validate_dataset(out, sample=8)
    assert report.ok, [str(f) for f in report.findings]
    _same_as_original(dataset[0], out)


def _same_as_original(ref, out):
    """Same problems, rows, shards and scenes as the undamaged dataset (shards are pure functions
    of config, seed and shard)."""
    assert _rows(out) == _rows(ref)
    a, b = open_dataset(out), open_dataset(ref)
    assert [s.id for s in a.shards()] == [s.id for s in b.shards()]
    for s in a.shards():
        sa, sb = a.open_shard(s.id), b.open_shard(s.id)
        for spec in SCENE_ARRAYS:
            np.testing.assert_array_equal(sa.read(spec.name), sb.read(spec.name), err_msg=f"{s.id}/{spec.name}")
        np.testing.assert_array_equal(sa.read("problem_id"), sb.read("problem_id"))
