"""Index columns added within schema v1 (the trajectory-quality columns of issue 14): datasets
written before them still read, validate-conform and stay comparable; the columns read as null."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from schemas.index import ADDED_COLUMN_DEFAULTS, COLUMN_NAMES, QUALITY_COLUMNS, conform, rows_to_table
from schemas.reader import open_dataset

ART = Path(__file__).resolve().parents[1] / "artifacts"


def test_old_golden_lacks_the_columns_and_reads_them_as_null():
    for name in ("golden_v1", "golden_v1_pre_volumes"):
        root = ART / name
        stored = pq.read_schema(root / "index.parquet").names
        assert not set(QUALITY_COLUMNS) & set(stored)  # written before them
        ds = open_dataset(root)
        full = ds.read_index()
        assert full.column_names == list(COLUMN_NAMES)
        for c in QUALITY_COLUMNS:
            assert full[c].null_count == full.num_rows
        # explicit columns, in the order asked, on the index file and on the per-shard files
        cols = ["duration_s", "accepted", "first_step_ratio"]
        t = ds.read_index(columns=cols, split=ds.shards()[0].split)
        assert t.column_names == cols and t["duration_s"].null_count == t.num_rows
        shard = ds.open_shard(ds.shards()[0])
        t = shard.read_index(columns=["joint_step_cv", "problem_id"])
        assert t.column_names == ["joint_step_cv", "problem_id"] and t["joint_step_cv"].null_count == t.num_rows
        # numpy view (what stats uses): NaN
        assert np.isnan(t["joint_step_cv"].to_numpy(zero_copy_only=False).astype(float)).all()
        # validate's conform accepts the old per-shard table
        raw = pq.read_table(root / ds.shards()[0].index_path)
        assert conform(raw).column_names == list(COLUMN_NAMES)


def test_rows_without_the_columns_get_defaults_and_rows_with_them_keep_values():
    base = {"problem_id": 1, "scene_id": 2, "scene_index": 0, "pair_index": 0, "scene_type": "cubby",
            "problem_type": "task", "expert": "global", "direction": "forward", "split": "train",
            "accepted": True, "error_codes": [], "shard": "train-00000", "row": 0, "scene_row": 0, "seed": 0}
    t = rows_to_table([base, {**base, "problem_id": 3, "duration_s": 1.5, "first_step_ratio": 0.08}])
    assert set(ADDED_COLUMN_DEFAULTS) >= set(QUALITY_COLUMNS)
    assert t["duration_s"].to_pylist() == [None, 1.5]
    assert t["first_step_ratio"].to_pylist()[1] == np.float32(0.08)
    assert np.isnan(t["ee_path_length_m"].to_pylist()[0])  # the older metric columns stay NaN


def test_stats_of_an_old_dataset_show_the_quality_as_not_recorded():
    """`mpigen stats` on a dataset written before the quality columns: the quality block is None
    ("-" in the table), everything else as before."""
    from datagen.stats import dataset_stats, format_report

    stats = dataset_stats(str(ART / "golden_v1_pre_volumes"))
    total = next(g for g in stats["groups"] if g["scene_type"] == "all" and g["expert"] == "all")
    assert total["accepted"] > 0 and total["ee_rotation_deg"]["mean"] is not None
    q = total["quality"]
    assert q["duration_s"]["mean"] is None and q["duration_s"]["n"] == 0
    assert q["first_step_ratio"]["median"] is None and q["joint_step_cv"]["median"] is None
    assert q["rotation_deg"]["mean"] == total["ee_rotation_deg"]["mean"]  # an older column: still there
    assert "trajectory quality" in format_report(stats)
