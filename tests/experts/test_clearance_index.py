"""min_clearance_m in the index: new rows carry it, older datasets read null, stats report it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa

from datagen.stats import clearance_stats, compute_stats, format_clearance, plot_clearance
from schemas.index import ADDED_COLUMNS, COLUMN_NAMES, conform, rows_to_table
from schemas.reader import open_dataset

GOLDEN = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1"


def _row(i: int, accepted: bool, clearance):
    row = {
        "problem_id": i, "scene_id": 1, "scene_index": 0, "pair_index": i, "scene_type": "tabletop",
        "problem_type": "task", "expert": "global" if i % 2 else "hybrid", "direction": "forward", "split": "train",
        "accepted": accepted, "error_codes": [] if accepted else ["low_clearance"], "shard": "s",
        "row": i if accepted else -1, "scene_row": 0, "seed": 1,
    }
    if clearance is not None:
        row["min_clearance_m"] = clearance
    return row


def test_rows_without_the_column_read_null_and_with_it_keep_the_value():
    table = rows_to_table([_row(0, True, 0.012), _row(1, False, None), _row(2, True, float("nan"))])
    values = table["min_clearance_m"].to_pylist()
    assert math.isclose(values[0], 0.012, rel_tol=1e-6) and values[1] is None and math.isnan(values[2])
    # an older table without the column conforms with nulls
    old = table.drop_columns(list(ADDED_COLUMNS))
    assert conform(old)["min_clearance_m"].null_count == 3 and conform(old).column_names == list(COLUMN_NAMES)


def test_golden_dataset_written_before_the_column_reads_null():
    ds = open_dataset(str(GOLDEN))
    both = ds.read_index(columns=["accepted", "min_clearance_m"])
    assert both.column_names == ["accepted", "min_clearance_m"]
    assert both["min_clearance_m"].null_count == both.num_rows > 0
    assert ds.read_index()["min_clearance_m"].null_count == both.num_rows
    stats = clearance_stats(both)
    assert stats["count"] == 0 and "written before" in format_clearance(stats)


def test_clearance_stats_and_histogram(tmp_path):
    rows = [_row(i, True, c) for i, c in enumerate([0.002, 0.006, 0.02, 0.03])] + [_row(9, False, 0.001)]
    table = rows_to_table(rows)
    stats = compute_stats(table)["clearance"]
    assert stats["count"] == 4  # rejected rows do not count
    assert math.isclose(stats["min_m"], 0.002, rel_tol=1e-5)
    assert stats["under_pct"] == {"5mm": 25.0, "10mm": 50.0}
    assert "min 2.0 mm" in format_clearance(stats)
    png = tmp_path / "c.png"
    assert plot_clearance(table, str(png)) and png.stat().st_size > 1000
    assert not plot_clearance(rows_to_table([_row(1, False, None)]), str(tmp_path / "none.png"))
    assert isinstance(table["min_clearance_m"].type, type(pa.float32()))
    np.testing.assert_allclose(sorted(v for v in table["min_clearance_m"].to_pylist()), [0.001, 0.002, 0.006, 0.02, 0.03],
                               rtol=1e-6)
