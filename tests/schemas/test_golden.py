"""The committed golden dataset (tests/artifacts/golden_v1, written by make_golden_shard.py) still
reads back, bit for bit, with the current reader and with plain zarr + pyarrow; the older golden
dataset written before the support-volume arrays (golden_v1_pre_volumes) still reads, as "no volumes"."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import zarr

from schemas.arrays import ARRAYS, REQUIRED_ARRAYS, VOLUME_ARRAYS
from schemas.integrity import check_arrays, check_files
from schemas.reader import open_dataset

ART = Path(__file__).resolve().parents[1] / "artifacts"
PRE_VOLUMES = ART / "golden_v1_pre_volumes"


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
    assert shard.has_volumes
    for name in ARRAYS:
        np.testing.assert_array_equal(shard.read(name), expected.arrays[name], err_msg=name)
    assert ds.read_index().to_pylist() == expected.index.to_pylist()
    # the golden shard has trajectories with and without a goal volume
    goal = shard.read("goal_volume")
    assert (goal >= 0).any() and (goal == -1).any()
    row = int(np.flatnonzero(goal >= 0)[0])
    vol, negs = shard.volumes(row)
    sr = int(shard.read("scene_row")[row])
    np.testing.assert_array_equal(vol.center, expected.arrays["volume_centers"][sr, goal[row]])
    assert len(negs) == int(expected.arrays["negative_volumes"][row].sum())


def test_golden_plain_readers():
    gen = _generator()
    m = json.loads((gen.GOLDEN / "manifest.json").read_text())
    e = m["shards"][0]
    g = zarr.open_group(str(gen.GOLDEN / e["path"]), mode="r")
    assert g["trajectories"].shape == (e["num_trajectories"], 50, 7)
    assert g.attrs["mpigen"]["schema_version"] == 1
    v = g.attrs["mpigen"]["num_volumes"]
    assert g["volume_centers"].shape == (e["num_scenes"], v, 3)
    assert g["negative_volumes"].shape == (e["num_trajectories"], v) and g["negative_volumes"].dtype == bool
    t = pq.read_table(gen.GOLDEN / "index.parquet")
    assert t.num_rows == e["num_problems"] and t.schema.field("problem_id").type == "int64"


def test_pre_volume_golden_still_reads_as_no_volumes():
    """A v1 dataset written before the volume arrays: same content for every older array, passes
    the integrity checks, and reads as "no volumes"."""
    expected = _generator().golden_data()
    ds = open_dataset(PRE_VOLUMES)
    entry = ds.shards()[0]
    assert "goal_volume" not in entry.arrays
    assert check_files(ds.location, entry) == [] and check_arrays(ds.location, entry) == []
    shard = ds.open_shard(entry)
    assert not shard.has_volumes
    for name in REQUIRED_ARRAYS:
        np.testing.assert_array_equal(shard.read(name), expected.arrays[name], err_msg=name)
    vols = shard.volume_arrays()
    assert set(VOLUME_ARRAYS) <= set(vols)
    assert np.all(vols["goal_volume"] == -1) and not vols["negative_volumes"].any()
    assert shard.volumes(0) == (None, ())
    assert shard.scene(0)["num_volumes"] == 0
    assert ds.read_index().to_pylist() == expected.index.to_pylist()
