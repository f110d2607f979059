"""Columns of the Parquet index: one row per attempted problem, accepted or rejected.

Every shard has its own rows (`shards/<id>.parquet`); `index.parquet` concatenates the rows of the
shards it lists in its key-value metadata (INDEX_SHARDS_KEY). Strings are plain UTF-8 (Parquet
dictionary-encodes them on disk); `error_codes` is list<string>; nothing needs unpickling.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import pyarrow as pa

from schemas.ids import DIRECTIONS, EXPERTS

SCENE_TYPES = ("tabletop", "cubby", "merged_cubby", "dresser")
PROBLEM_TYPES = ("neutral", "task")
SPLITS = ("train", "val", "test")

#: Error codes written by the experts (experts/ architecture) and by datagen
#: (`timeout`: the hard per-problem timeout cut the planner; `worker_crash`: the solver process died).
ERROR_CODES = (
    "env_collision", "self_collision", "joint_limit", "miss_position", "miss_orientation",
    "wrong_volume", "high_jerk", "timeout", "no_ik", "no_plan", "start_invalid", "goal_invalid",
    "worker_crash",
)

#: Parquet key-value metadata key of index.parquet: JSON list of the shard ids it holds.
INDEX_SHARDS_KEY = b"mpigen.shards"
#: Parquet key-value metadata key holding the schema version.
INDEX_VERSION_KEY = b"mpigen.schema_version"


@dataclass(frozen=True)
class Column:
    """One index column: name, Arrow type, meaning (with units)."""

    name: str
    type: pa.DataType
    doc: str


#: Finger opening [m per finger] of rows and datasets that do not record one (the paper's).
DEFAULT_FINGER_WIDTH_M = 0.025

#: Columns added after the first datasets, with the value their rows read as when absent.
DEFAULTED_COLUMNS = {"finger_width_m": DEFAULT_FINGER_WIDTH_M}


def job_finger_width(job) -> float:
    """The finger opening [m per finger] of a dataset from its manifest's job config (``finger_width``;
    DEFAULT_FINGER_WIDTH_M when the job does not record one: older datasets and default jobs)."""
    value = job.get("finger_width") if isinstance(job, Mapping) else None
    return DEFAULT_FINGER_WIDTH_M if value is None else float(value)


METRIC_COLUMNS = ("ee_path_length_m", "ee_rotation_deg", "sparc_joint", "sparc_ee",
                  "final_position_error_m", "final_rotation_error_deg", "max_jerk")

INDEX_COLUMNS: tuple[Column, ...] = (
    Column("problem_id", pa.int64(), "unique, stable problem id (schemas.ids.problem_id)"),
    Column("scene_id", pa.int64(), "scene id (schemas.ids.scene_id)"),
    Column("scene_index", pa.int64(), "scene index within the job"),
    Column("pair_index", pa.int32(), "start/target pair index within the scene"),
    Column("scene_type", pa.string(), "tabletop | cubby | merged_cubby | dresser"),
    Column("problem_type", pa.string(), "neutral | task"),
    Column("expert", pa.string(), "global | hybrid"),
    Column("direction", pa.string(), "forward | backward"),
    Column("split", pa.string(), "train | val | test (assigned per scene)"),
    Column("accepted", pa.bool_(), "the trajectory passed verification and is stored"),
    Column("error_codes", pa.list_(pa.string()), "why it was rejected (empty when accepted)"),
    Column("shard", pa.string(), "id of the shard holding the row"),
    Column("row", pa.int32(), "row in the shard's trajectory arrays; -1 when rejected"),
    Column("scene_row", pa.int32(), "row in the shard's scene arrays"),
    Column("seed", pa.int64(), "job seed (scene rng: SeedSequence([seed, scene_index]))"),
    Column("plan_time_s", pa.float32(), "planner wall time [s]"),
    Column("total_time_s", pa.float32(), "expert wall time incl. smoothing and verification [s]"),
    Column("ee_path_length_m", pa.float32(), "end-effector path length [m] (NaN: no trajectory)"),
    Column("ee_rotation_deg", pa.float32(), "end-effector orientation travelled [deg]"),
    Column("sparc_joint", pa.float32(), "SPARC of the joint-speed profile"),
    Column("sparc_ee", pa.float32(), "SPARC of the end-effector speed profile"),
    Column("final_position_error_m", pa.float32(), "final right_gripper position error [m]"),
    Column("final_rotation_error_deg", pa.float32(), "final right_gripper rotation error [deg]"),
    Column("max_jerk", pa.float32(), "max |third difference| of the 50 steps [rad]"),
    Column("finger_width_m", pa.float32(), "opening of each finger [m] the problem was planned and verified with "
                                           "(absent in older datasets: read as 0.025)"),
)

COLUMN_NAMES = tuple(c.name for c in INDEX_COLUMNS)


def index_schema(shard_ids: Iterable[str] | None = None) -> pa.Schema:
    """The Arrow schema of the index; `shard_ids` go into index.parquet's metadata."""
    from schemas.version import SCHEMA_VERSION

    meta = {INDEX_VERSION_KEY: str(SCHEMA_VERSION).encode()}
    if shard_ids is not None:
        meta[INDEX_SHARDS_KEY] = json.dumps(sorted(shard_ids)).encode()
    return pa.schema([pa.field(c.name, c.type) for c in INDEX_COLUMNS], metadata=meta)


def rows_to_table(rows: Iterable[Mapping]) -> pa.Table:
    """Build an index table from row dicts (missing metric values become NaN).

    Raises:
        ValueError: a row lacks a required (non-metric) column or has a column the schema lacks.
    """
    rows = list(rows)
    names = set(COLUMN_NAMES)
    data: dict[str, list] = {n: [] for n in COLUMN_NAMES}
    for i, r in enumerate(rows):
        extra = set(r) - names
        if extra:
            raise ValueError(f"index row {i} has unknown columns {sorted(extra)}; known: {COLUMN_NAMES}")
        for n in COLUMN_NAMES:
            if n in r:
                v = r[n]
            elif n in METRIC_COLUMNS or n in ("plan_time_s", "total_time_s"):
                v = float("nan")
            elif n in DEFAULTED_COLUMNS:
                v = DEFAULTED_COLUMNS[n]
            else:
                raise ValueError(f"index row {i} lacks column {n!r}")
            data[n].append(v)
    return pa.Table.from_pydict(data, schema=index_schema())


def conform(table: pa.Table) -> pa.Table:
    """Cast `table` to the index schema (column order and types), dropping schema metadata. Columns of
    :data:`DEFAULTED_COLUMNS` that an older table lacks are added with their default.

    Raises:
        ValueError: a column is missing.
    """
    for name, value in DEFAULTED_COLUMNS.items():
        if name not in table.column_names:
            table = table.append_column(name, pa.array([value] * table.num_rows, type=pa.float32()))
    missing = [n for n in COLUMN_NAMES if n not in table.column_names]
    if missing:
        raise ValueError(f"index table lacks columns {missing}")
    return table.select(list(COLUMN_NAMES)).cast(index_schema())


def check_values(table: pa.Table) -> list[str]:
    """Enumerated columns hold only their allowed values; returns a list of problems (empty: fine)."""
    import pyarrow.compute as pc

    problems = []
    for name, allowed in (("scene_type", SCENE_TYPES), ("problem_type", PROBLEM_TYPES),
                          ("expert", EXPERTS), ("direction", DIRECTIONS), ("split", SPLITS)):
        bad = pc.unique(table.filter(pc.invert(pc.is_in(table[name], pa.array(allowed))))[name])
        if len(bad):
            problems.append(f"column {name} has values {bad.to_pylist()} outside {allowed}")
    return problems
