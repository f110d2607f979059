"""The committed golden dataset (tests/artifacts/golden_v1, written by make_golden_shard.py) still
reads back, bit for bit, with the current reader and with plain zarr + pyarrow."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import zarr

from schemas.arrays import ARRAYS
from schemas.integrity import check_arrays, check_files
from schemas.reader import open_dataset

ART = Path(__file__).resolve().parents[1] / "artifacts"


def _generator():
    spec = importlib.util.spec_from_file_location("make_golden_shard", ART / "make_golden_shard.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_golden_reads_back_identically():
    gen = _generator()
    expected = gen.golden_data()
    ds = open_dataset(gen.GOLDEN)
    assert ds.schema_version == 1 and [s.id for s in ds.shards()] == [expected.shard_id]
    entry = ds.shards()[0]
    assert check_files(ds.location, entry) == [] and check_arrays(ds.location, entry) == []
    shard = ds.open_shard(entry)
    for name in ARRAYS:
        np.testing.assert_array_equal(shard.read(name), expected.arrays[name], err_msg=name)
    assert ds.read_index().to_pylist() == expected.index.to_pylist()


def test_golden_plain_readers():
    gen = _generator()
    m = json.loads((gen.GOLDEN / "manifest.json").read_text())
    e = m["shards"][0]
    g = zarr.open_group(str(gen.GOLDEN / e["path"]), mode="r")
    assert g["trajectories"].shape == (e["num_trajectories"], 50, 7)
    assert g.attrs["mpigen"]["schema_version"] == 1
    t = pq.read_table(gen.GOLDEN / "index.parquet")
    assert t.num_rows == e["num_problems"] and t.schema.field("problem_id").type == "int64"
