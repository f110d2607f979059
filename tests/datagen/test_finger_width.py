"""The finger opening of a generation job: config field, index column (old datasets read as 0.025),
manifest job config, and the experts of a solver process planning with it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from datagen.config import JobConfig
from datagen.exceptions import JobConfigError
from schemas.index import COLUMN_NAMES, DEFAULT_FINGER_WIDTH_M, conform, job_finger_width, rows_to_table
from schemas.reader import open_dataset

GOLDEN = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1"


def test_job_config_field():
    assert JobConfig().finger_width == 0.025
    assert "finger_width" not in JobConfig().to_dict(content_only=True)  # default manifests stay as before
    cfg = JobConfig(finger_width=0.04)
    assert cfg.to_dict(content_only=True)["finger_width"] == 0.04
    assert JobConfig.from_mapping(cfg.to_dict()).finger_width == 0.04
    assert job_finger_width(cfg.to_dict(content_only=True)) == 0.04 and job_finger_width({}) == 0.025
    for bad, words in ((0.05, "must be <= 0.04"), (-0.01, "must be >= 0.0"), ("open", "must be a finite number")):
        with pytest.raises(JobConfigError, match=f"finger_width.*{words}"):
            JobConfig(finger_width=bad)


def _row(**extra):
    row = {"problem_id": 1, "scene_id": 2, "scene_index": 0, "pair_index": 0, "scene_type": "tabletop",
           "problem_type": "neutral", "expert": "global", "direction": "forward", "split": "train",
           "accepted": False, "error_codes": ["no_plan"], "shard": "s0", "row": -1, "scene_row": 0, "seed": 0}
    row.update(extra)
    return row


def test_index_column_and_old_tables():
    assert "finger_width_m" in COLUMN_NAMES
    t = rows_to_table([_row(), _row(problem_id=3, finger_width_m=0.04)])
    np.testing.assert_allclose(t["finger_width_m"].to_numpy(), [0.025, 0.04], rtol=1e-6)
    old = t.drop_columns(["finger_width_m"])  # a table written before the column existed
    np.testing.assert_allclose(conform(old)["finger_width_m"].to_numpy(), [0.025, 0.025])
    assert conform(old).schema == conform(t).schema and DEFAULT_FINGER_WIDTH_M == 0.025


def test_old_dataset_reads_as_0025():
    """The committed golden dataset predates the column: its rows read as 0.025, by column too."""
    import pyarrow.parquet as pq

    assert "finger_width_m" not in pq.read_schema(GOLDEN / "index.parquet").names
    ds = open_dataset(GOLDEN)
    t = ds.read_index(columns=["problem_id", "finger_width_m"])
    assert t.num_rows > 0 and t.column_names == ["problem_id", "finger_width_m"]
    assert set(t["finger_width_m"].to_pylist()) == {float(np.float32(0.025))}
    assert t.schema.field("finger_width_m").type == pa.float32()
    assert set(ds.read_index()["finger_width_m"].to_pylist()) == {float(np.float32(0.025))}
    shard = ds.open_shard(ds.shards()[0])
    assert set(shard.read_index(columns=["finger_width_m"])["finger_width_m"].to_pylist()) == {float(np.float32(0.025))}
    assert job_finger_width(ds.job) == 0.025


def test_solver_plans_with_the_job_width():
    """A solver process of a 0.04 job hands the width to the expert (checkers built at 0.04) and its
    accepted trajectories verify with the fingers open."""
    from datagen.solver import SolverState
    from experts.verify import verify

    cfg = JobConfig.from_mapping({"num_scenes": 1, "experts": "global", "seed": 3, "finger_width": 0.04,
                                  "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 1}})
    state = SolverState(cfg.to_dict())
    head, _ = state.build_scene(0)
    assert head["ok"], head
    pair = state.pairs[0]
    header, arrays = state.solve(0, pair.pair_index, "global", False)
    trajectories = {o.direction: o.trajectory for o in state.outcomes}
    scene = state.expert("global")._last_scene
    assert scene.finger_width == 0.04 and scene.checker.finger_width == 0.04
    for o in header["outcomes"]:
        if o["accepted"]:
            problem = dataclasses.replace(pair, finger_width=0.04).problem(o["direction"])
            assert problem.finger_width == 0.04
            assert verify(trajectories[o["direction"]], problem, symmetric_grasp=True) == ()  # as the expert judged it
