"""Writer -> reader round trips through the real Zarr v3 / Parquet writer (synthetic content)."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from schemas import SCHEMA_VERSION, DatasetExistsError, DatasetNotFoundError, SchemaVersionError
from schemas.arrays import ARRAYS
from schemas.index import COLUMN_NAMES
from schemas.integrity import check_arrays, check_files
from schemas.layout import INDEX_PATH, MANIFEST_PATH
from schemas.reader import open_dataset
from schemas.synthetic import synthetic_shard
from schemas.writer import DatasetWriter


def _write(path, shards=3, **kw):
    w = DatasetWriter(path, {"seed": 7, "name": "t"})
    data = [synthetic_shard(1, i, **kw) for i in range(shards)]
    for d in data:
        w.write_shard(d)
    w.write_index()
    return data


def test_round_trip_reader(tmp_path):
    data = _write(tmp_path / "ds", num_scenes=5, problems_per_scene=8)
    ds = open_dataset(tmp_path / "ds")
    assert ds.schema_version == SCHEMA_VERSION
    assert [s.id for s in ds.shards("train")] == [d.shard_id for d in data]
    assert ds.shards("val") == []
    for d in data:
        shard = ds.open_shard(d.shard_id)
        for name in ARRAYS:
            got = shard.read(name)
            assert got.dtype == np.dtype(ARRAYS[name].dtype)
            np.testing.assert_array_equal(got, d.arrays[name], err_msg=name)
        assert shard.read_index().to_pylist() == d.index.to_pylist()
    index = ds.read_index()
    assert index.num_rows == sum(d.num_problems for d in data)
    assert index.column_names == list(COLUMN_NAMES)
    # random access by (shard, row) from the index
    acc = [r for r in index.to_pylist() if r["accepted"]][3]
    d = next(x for x in data if x.shard_id == acc["shard"])
    np.testing.assert_array_equal(ds.trajectory(acc["shard"], acc["row"]), d.arrays["trajectories"][acc["row"]])


def test_plain_zarr_and_pyarrow_read(tmp_path):
    """Outside readers need nothing from mpigen: zarr.open_group + pyarrow.parquet."""
    data = _write(tmp_path / "ds", shards=2, num_scenes=40, problems_per_scene=8)  # > 64 rows: sharded
    manifest = json.loads((tmp_path / "ds" / MANIFEST_PATH).read_text())
    assert manifest["schema_version"] == 1 and len(manifest["shards"]) == 2
    for entry, d in zip(manifest["shards"], data):
        g = zarr.open_group(str(tmp_path / "ds" / entry["path"]), mode="r")
        assert g.attrs["mpigen"]["shard_id"] == entry["id"]
        np.testing.assert_array_equal(g["trajectories"][:], d.arrays["trajectories"])
        assert g["trajectories"].shape == (entry["num_trajectories"], 50, 7)
        rows = pq.read_table(tmp_path / "ds" / entry["index_path"])
        assert rows.num_rows == entry["num_problems"]
    index = pq.read_table(tmp_path / "ds" / INDEX_PATH)
    assert index.schema.field("error_codes").type.value_type == "string"
    assert index.num_rows == sum(d.num_problems for d in data)


def test_fsspec_memory_url_round_trip():
    url = "memory://mpigen-test/ds-roundtrip"
    data = _write(url, shards=2)
    ds = open_dataset(url)
    assert [s.id for s in ds.shards()] == [d.shard_id for d in data]
    np.testing.assert_array_equal(ds.open_shard(data[1].shard_id).read("trajectories"),
                                  data[1].arrays["trajectories"])
    assert check_files(ds.location, ds.shards()[0]) == []
    assert ds.read_index().num_rows == sum(d.num_problems for d in data)


def test_file_url(tmp_path):
    data = _write(f"file://{tmp_path}/ds", shards=1)
    ds = open_dataset(tmp_path / "ds")
    assert ds.shards()[0].num_trajectories == data[0].num_trajectories


def test_uncommitted_work_is_invisible_and_cleaned(tmp_path):
    _write(tmp_path / "ds", shards=1)
    shards = tmp_path / "ds" / "shards"
    # a half-written shard under a temporary name and a renamed shard never recorded in the manifest
    (shards / ".tmp-abc-train-000005.zarr").mkdir()
    (shards / "train-000009.zarr").mkdir()
    (shards / "train-000009.parquet").write_bytes(b"partial")
    ds = open_dataset(tmp_path / "ds")
    assert [s.id for s in ds.shards()] == ["train-000000"]
    assert ds.read_index().num_rows == ds.shards()[0].num_problems
    w = DatasetWriter(tmp_path / "ds", {"seed": 7, "name": "t"}, resume=True)
    assert sorted(w.removed) == ["shards/.tmp-abc-train-000005.zarr", "shards/train-000009.parquet",
                                 "shards/train-000009.zarr"]
    assert sorted(os.listdir(shards)) == ["train-000000.parquet", "train-000000.zarr"]
    assert w.committed() == {"train-000000"}


def test_index_parquet_stale_falls_back_to_shard_files(tmp_path):
    _write(tmp_path / "ds", shards=1)
    w = DatasetWriter(tmp_path / "ds", {"seed": 7, "name": "t"}, resume=True)
    extra = synthetic_shard(1, 1)
    w.write_shard(extra)  # committed but index.parquet not rebuilt yet
    ds = open_dataset(tmp_path / "ds")
    assert ds.read_index().num_rows == sum(s.num_problems for s in ds.shards())


def test_existing_dataset_needs_resume_and_same_job(tmp_path):
    _write(tmp_path / "ds", shards=1)
    with pytest.raises(DatasetExistsError, match="--resume"):
        DatasetWriter(tmp_path / "ds", {"seed": 7, "name": "t"})
    with pytest.raises(DatasetExistsError, match="'seed' differs"):
        DatasetWriter(tmp_path / "ds", {"seed": 8, "name": "t"}, resume=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("hi")
    with pytest.raises(DatasetExistsError, match="not an mpigen dataset"):
        DatasetWriter(tmp_path / "other", {})


def test_version_mismatch_says_how_to_convert(tmp_path):
    _write(tmp_path / "ds", shards=1)
    p = tmp_path / "ds" / MANIFEST_PATH
    m = json.loads(p.read_text())
    m["schema_version"] = 99
    p.write_text(json.dumps(m))
    with pytest.raises(SchemaVersionError, match=r"schema_version 99 .*regenerate.*mpigen generate"):
        open_dataset(tmp_path / "ds")


def test_missing_and_foreign_dataset(tmp_path):
    with pytest.raises(DatasetNotFoundError, match="does not exist"):
        open_dataset(tmp_path / "nope")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / MANIFEST_PATH).write_text('{"hello": 1}')
    with pytest.raises(DatasetNotFoundError, match="not an mpigen dataset"):
        open_dataset(tmp_path / "foreign")


def test_corrupt_chunk_is_named(tmp_path):
    _write(tmp_path / "ds", shards=1, num_scenes=40, problems_per_scene=8)
    ds = open_dataset(tmp_path / "ds")
    entry = ds.shards()[0]
    assert check_files(ds.location, entry) == [] and check_arrays(ds.location, entry) == []
    chunk = tmp_path / "ds" / entry.path / "trajectories" / "c" / "0" / "0" / "0"
    raw = bytearray(chunk.read_bytes())
    raw[100] ^= 0xFF  # one flipped byte inside the first inner chunk
    chunk.write_bytes(bytes(raw))
    files = check_files(ds.location, entry)
    assert [f.where for f in files] == [f"{entry.path}/trajectories/c/0/0/0"]
    assert "checksum mismatch" in files[0].message
    arrays = check_arrays(ds.location, entry)
    assert arrays and arrays[0].where.startswith(f"{entry.path}/trajectories chunk 0")


def test_shard_data_rejects_inconsistent_content():
    good = synthetic_shard(0, 0)
    arrays = dict(good.arrays)
    arrays["problem_id"] = arrays["problem_id"][::-1].copy()
    from schemas.shard import ShardData

    if good.num_trajectories > 1:
        with pytest.raises(ValueError, match="problem_id does not match"):
            ShardData(good.shard_id, good.split, arrays, good.index)
    with pytest.raises(ValueError, match="shard_id"):
        ShardData("val-000000", "train", good.arrays, good.index)
    bad = dict(good.arrays)
    bad["trajectories"] = np.zeros((good.num_trajectories, 49, 7), np.float32)
    with pytest.raises(ValueError, match="array trajectories: shape"):
        ShardData(good.shard_id, good.split, bad, good.index)


def test_volume_arrays_checked_and_optional(tmp_path):
    from schemas.arrays import VOLUME_ARRAYS
    from schemas.shard import ShardData

    good = synthetic_shard(3, 0, num_scenes=6, problems_per_scene=8, accept_rate=1.0)
    goal = good.arrays["goal_volume"]
    has = np.flatnonzero(goal >= 0)
    assert len(has) and (good.arrays["negative_volumes"].sum(axis=1) > 0).any()
    # leaving every volume array out = "no volumes"; leaving some out is an error
    bare = {k: v for k, v in good.arrays.items() if k not in VOLUME_ARRAYS}
    none = ShardData(good.shard_id, good.split, bare, good.index)
    assert np.all(none.arrays["goal_volume"] == -1) and none.arrays["negative_volumes"].shape == (len(goal), 1)
    with pytest.raises(ValueError, match="missing.*negative_volumes"):
        ShardData(good.shard_id, good.split, {**bare, "goal_volume": goal}, good.index)
    r = int(has[0])
    real = int(good.arrays["num_volumes"][good.arrays["scene_row"][r]])
    bad = dict(good.arrays)
    bad["goal_volume"] = goal.copy()
    bad["goal_volume"][r] = real  # a padding row of its scene
    with pytest.raises(ValueError, match="goal_volume"):
        ShardData(good.shard_id, good.split, bad, good.index)
    bad = dict(good.arrays)
    bad["negative_volumes"] = good.arrays["negative_volumes"].copy()
    bad["negative_volumes"][r, goal[r]] = True
    with pytest.raises(ValueError, match="own goal volume"):
        ShardData(good.shard_id, good.split, bad, good.index)
    # round trip through the writer and reader
    w = DatasetWriter(tmp_path / "ds", {"seed": 0})
    w.write_shard(good)
    shard = open_dataset(tmp_path / "ds").open_shard(good.shard_id)
    vols = shard.volume_arrays()
    for name in VOLUME_ARRAYS:
        np.testing.assert_array_equal(vols[name], good.arrays[name], err_msg=name)
    vol, negs = shard.volumes(r)
    sr = int(good.arrays["scene_row"][r])
    np.testing.assert_array_equal(vol.dims, good.arrays["volume_dims"][sr, goal[r]])
    assert len(negs) == int(good.arrays["negative_volumes"][r].sum())
