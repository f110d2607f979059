"""Every difference between two datasets' committed content: shard ids, every array of every shard
(bytes, dtype, shape) and every index column (per shard and index.parquet), timing columns aside.

    python tests/datagen/dataset_diff.py A B        # exit 0 and "identical: ..." or the differences

Used by the reproducibility tests, and to check that a refactor leaves the bytes alone: generate
the same small job with the old code and the new one, then compare the two outputs.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pyarrow.parquet as pq

from schemas.arrays import ARRAYS
from schemas.reader import open_dataset

#: Wall-clock columns: never reproducible.
TIMING_COLUMNS = ("plan_time_s", "total_time_s")


def _column(table, name: str) -> list:
    return ["nan" if isinstance(v, float) and math.isnan(v) else v for v in table[name].to_pylist()]


def _table_differences(what: str, ta, tb) -> list[str]:
    if ta.column_names != tb.column_names:
        return [f"{what}: columns {ta.column_names} != {tb.column_names}"]
    return [f"{what}: column {name} differs" for name in ta.column_names
            if name not in TIMING_COLUMNS and _column(ta, name) != _column(tb, name)]


def differences(a, b) -> list[str]:
    """What differs between datasets `a` and `b` (paths or URLs); empty: identical content."""
    da, db = open_dataset(a), open_dataset(b)
    ids_a, ids_b = sorted(e.id for e in da.shards()), sorted(e.id for e in db.shards())
    if ids_a != ids_b:
        return [f"shards {ids_a} != {ids_b}"]
    out = []
    for sid in ids_a:
        sa, sb = da.open_shard(sid), db.open_shard(sid)
        for name in ARRAYS:
            x, y = sa.read(name), sb.read(name)
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                out.append(f"{sid}/{name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}, bytes differ")
        out += _table_differences(f"{sid} index", sa.read_index(), sb.read_index())
    out += _table_differences("index.parquet", pq.read_table(da.location.path("index.parquet")),
                              pq.read_table(db.location.path("index.parquet")))
    return out


def summary(a) -> str:
    ds = open_dataset(a)
    shards = [ds.open_shard(e.id) for e in ds.shards()]
    n = sum(len(s.read("trajectories")) for s in shards)
    rows = sum(s.read_index().num_rows for s in shards)
    types = sorted({t for s in shards for t in s.read_index(columns=["scene_type"])["scene_type"].to_pylist()})
    return f"{len(shards)} shards, {rows} index rows, {n} trajectories, scene types {types}"


if __name__ == "__main__":
    found = differences(sys.argv[1], sys.argv[2])
    print("\n".join(found) if found else f"identical: {summary(sys.argv[1])}")
    sys.exit(1 if found else 0)
