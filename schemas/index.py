"""Columns of the Parquet index: one row per attempted problem, accepted or rejected.

Every shard has its own rows (`shards/<id>.parquet`); `index.parquet` concatenates the rows of the
shards it lists in its key-value metadata (INDEX_SHARDS_KEY). Strings are plain UTF-8 (Parquet
dictionary-encodes them on disk); `error_codes` is list<string>; nothing needs unpickling.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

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
    "low_clearance", "start_mismatch", "worker_crash",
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


# --- trajectory quality (issue 14): added within schema v1; datasets written before read them as null
QUALITY_COLUMNS = ("duration_s", "ee_rotation_excess_deg", "first_step_ratio", "last_step_ratio", "joint_step_cv")

#: Finger opening [m per finger] of rows and datasets that do not record one (the paper's).
DEFAULT_FINGER_WIDTH_M = 0.025

#: Added columns whose rows read as a value (not null) when absent (part of ADDED_COLUMN_DEFAULTS).
DEFAULTED_COLUMNS: Mapping[str, object] = MappingProxyType({"finger_width_m": DEFAULT_FINGER_WIDTH_M})


def job_finger_width(job) -> float:
    """The finger opening [m per finger] of a dataset from its manifest's job config (``finger_width``;
    DEFAULT_FINGER_WIDTH_M when the job does not record one: older datasets and default jobs)."""
    value = job.get("finger_width") if isinstance(job, Mapping) else None
    return DEFAULT_FINGER_WIDTH_M if value is None else float(value)


METRIC_COLUMNS = ("ee_path_length_m", "ee_rotation_deg", "sparc_joint", "sparc_ee",
                  "final_position_error_m", "final_rotation_error_deg", "max_jerk") + QUALITY_COLUMNS + ("min_clearance_m",)


def metric_values(metrics: Mapping[str, object]) -> dict[str, float]:
    """The metric columns of an expert outcome's metrics as row values: names outside
    METRIC_COLUMNS are dropped, None becomes NaN (a metric the expert could not compute)."""
    return {k: float("nan") if v is None else float(v) for k, v in metrics.items() if k in METRIC_COLUMNS}


#: Columns added within schema v1 and the value that rows written before them read as (None: null).
#: Readers fill them in (:func:`with_added_columns`), so old datasets stay readable and comparable.
ADDED_COLUMN_DEFAULTS: Mapping[str, object] = MappingProxyType(
    {**{name: None for name in QUALITY_COLUMNS + ("min_clearance_m",)}, **DEFAULTED_COLUMNS})
#: The names of the columns added within schema v1.
ADDED_COLUMNS: tuple[str, ...] = tuple(ADDED_COLUMN_DEFAULTS)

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
    # trajectory quality (issue 14; null in datasets written before these columns)
    Column("duration_s", pa.float32(), "time span T of the 49 equal steps [s] (dt = T / 49; velocities Δq / dt)"),
    Column("ee_rotation_excess_deg", pa.float32(),
           "hand rotation travelled beyond the direct start→end rotation [deg] (ee_rotation_deg − direct angle)"),
    Column("first_step_ratio", pa.float32(), "first joint step ‖q1 − q0‖ / mean joint step"),
    Column("last_step_ratio", pa.float32(), "last joint step ‖q49 − q48‖ / mean joint step"),
    Column("joint_step_cv", pa.float32(), "coefficient of variation (std / mean) of the 49 joint step lengths"),
    Column("min_clearance_m", pa.float32(),
           "smallest mesh distance to the scene over the certified motion [m] (NaN: not certified; null: older dataset)"),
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
    """Build an index table from row dicts (missing metric values become NaN; missing columns of
    :data:`ADDED_COLUMN_DEFAULTS` their default, null for the quality columns).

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
            elif n in ADDED_COLUMN_DEFAULTS:
                v = ADDED_COLUMN_DEFAULTS[n]
            elif n in METRIC_COLUMNS or n in ("plan_time_s", "total_time_s"):
                v = float("nan")
            else:
                raise ValueError(f"index row {i} lacks column {n!r}")
            data[n].append(v)
    return pa.Table.from_pydict(data, schema=index_schema())


def with_added_columns(table: pa.Table, wanted: Sequence[str] | None = None) -> pa.Table:
    """`table` plus the columns of :data:`ADDED_COLUMN_DEFAULTS` it lacks (all, or those in `wanted`),
    filled with their defaults: how a dataset written before a column reads it."""
    types = {c.name: c.type for c in INDEX_COLUMNS}
    for name, default in ADDED_COLUMN_DEFAULTS.items():
        if name not in table.column_names and (wanted is None or name in wanted):
            table = table.append_column(pa.field(name, types[name]), pa.array([default] * table.num_rows, types[name]))
    return table


def fill_added_columns(table: pa.Table, columns: Iterable[str] | None = None) -> pa.Table:
    """:func:`with_added_columns` (the name the clearance column's callers use)."""
    return with_added_columns(table, None if columns is None else list(columns))


def conform(table: pa.Table) -> pa.Table:
    """Cast `table` to the index schema (column order and types), dropping schema metadata.
    Columns added within v1 that an older table lacks are filled in (:func:`with_added_columns`).

    Raises:
        ValueError: a column is missing.
    """
    table = with_added_columns(table)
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
