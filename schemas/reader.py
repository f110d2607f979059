"""Reading a dataset (local path or fsspec URL) through its manifest: committed shards only.

    ds = open_dataset("data/demo")                 # or "s3://bucket/ds", "file:///..."
    for entry in ds.shards("train"):               # ShardEntry (id, counts, checksums)
        shard = ds.open_shard(entry)               # lazy: nothing read yet
        traj = shard.array("trajectories")         # zarr.Array [n, 50, 7] float32, sliced lazily
        rows = shard.read_index()                  # pyarrow.Table of the shard's index rows
    index = ds.read_index(columns=["problem_id", "accepted"], split="val")

Nothing on this path unpickles: arrays are numeric Zarr v3, the index is Parquet, the manifest JSON.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas.arrays import ARRAYS, OBSTACLE_ARRAYS, VOLUME_ARRAYS, no_volumes
from schemas.exceptions import DatasetNotFoundError, SchemaError
from schemas.index import DEFAULTED_COLUMNS, INDEX_SHARDS_KEY, index_schema
from schemas.layout import INDEX_PATH, MANIFEST_PATH
from schemas.manifest import Manifest, ShardEntry
from schemas.storage import Location


@dataclass(frozen=True)
class VolumeBox:
    """A stored support volume: an oriented box (centre [m], full sides [m], quaternion w, x, y, z),
    base frame. Has the attributes of robot.primitives.Cuboid that point-in-box tests use."""

    center: np.ndarray
    dims: np.ndarray
    quat: np.ndarray


def trajectory_volumes(volumes: dict[str, np.ndarray], row: int) -> tuple[VolumeBox | None, tuple[VolumeBox, ...]]:
    """(goal support volume or None, negative volumes) of trajectory `row` from a shard's volume
    arrays (`Shard.volume_arrays()`)."""
    sr = int(volumes["scene_row"][row])

    def box(k: int) -> VolumeBox:
        return VolumeBox(np.asarray(volumes["volume_centers"][sr, k], np.float64),
                         np.asarray(volumes["volume_dims"][sr, k], np.float64),
                         np.asarray(volumes["volume_quats"][sr, k], np.float64))

    g = int(volumes["goal_volume"][row])
    negatives = tuple(box(int(k)) for k in np.flatnonzero(volumes["negative_volumes"][row]))
    return (box(g) if g >= 0 else None), negatives


class Shard:
    """One committed shard, opened lazily.

    Attributes:
        entry: its manifest entry.
    """

    def __init__(self, location: Location, entry: ShardEntry):
        self._location = location
        self.entry = entry
        self._group = None
        self._has: dict[str, bool] = {}

    @property
    def id(self) -> str:
        return self.entry.id

    @property
    def num_trajectories(self) -> int:
        return self.entry.num_trajectories

    @property
    def num_scenes(self) -> int:
        return self.entry.num_scenes

    @property
    def group(self):
        """The shard's zarr.Group (opened read-only on first use)."""
        if self._group is None:
            import zarr

            store = self._location.zarr_store(self.entry.path, read_only=True)
            self._group = zarr.open_group(store=store, mode="r", zarr_format=3)
        return self._group

    def array(self, name: str):
        """The zarr.Array `name` (lazy; slice it to read).

        Raises:
            SchemaError: the group lacks the array.
        """
        if name not in ARRAYS:
            raise KeyError(f"unknown array {name!r}; arrays: {sorted(ARRAYS)}")
        try:
            return self.group[name]
        except KeyError:
            raise SchemaError(f"shard {self.id}: array {name!r} missing from {self.entry.path}") from None

    def read(self, name: str) -> np.ndarray:
        """The whole array `name` as numpy."""
        return self.array(name)[...]

    def has(self, name: str) -> bool:
        """Whether the shard stores array `name` (optional arrays are absent in older shards)."""
        if name not in self._has:
            try:
                self.group[name]
                self._has[name] = True
            except KeyError:
                self._has[name] = False
        return self._has[name]

    @property
    def has_volumes(self) -> bool:
        """Whether the shard stores support volumes (shards written before them do not)."""
        return self.has("goal_volume")

    def volume_arrays(self) -> dict[str, np.ndarray]:
        """The support-volume arrays (VOLUME_ARRAYS) plus `scene_row`, as numpy. A shard written
        before the volume arrays existed reads as `schemas.arrays.no_volumes` (no volumes)."""
        scene_row = self.read("scene_row")
        if self.has_volumes:
            out = {name: self.read(name) for name in VOLUME_ARRAYS}
        else:
            out = no_volumes(len(scene_row), self.num_scenes)
        out["scene_row"] = scene_row
        return out

    def volumes(self, row: int) -> tuple[VolumeBox | None, tuple[VolumeBox, ...]]:
        """(goal support volume or None, negative volumes) of trajectory `row`."""
        row = int(row)
        if not self.has_volumes:
            return None, ()
        sr = int(self.array("scene_row")[row])
        one = {"scene_row": np.array([0]), "goal_volume": self.array("goal_volume")[row:row + 1],
               "negative_volumes": self.array("negative_volumes")[row:row + 1]}
        for name in ("volume_centers", "volume_dims", "volume_quats"):
            one[name] = self.array(name)[sr:sr + 1]
        return trajectory_volumes(one, 0)

    def trajectory(self, row: int) -> np.ndarray:
        """Trajectory `row`: (50, 7) float32 [rad]."""
        return self.array("trajectories")[int(row)]

    def scene(self, scene_row: int) -> dict[str, np.ndarray]:
        """The obstacle arrays of one scene (padded; see num_cuboids/num_cylinders), and its support
        volumes (`volume_centers`, `volume_dims`, `volume_quats`, `num_volumes`; zero volumes for a
        shard written before them)."""
        out = {name: self.array(name)[int(scene_row)] for name in OBSTACLE_ARRAYS}
        if self.has_volumes:
            for name in ("num_volumes", "volume_centers", "volume_dims", "volume_quats"):
                out[name] = self.array(name)[int(scene_row)]
        else:
            nv = no_volumes(0, 1)
            for name in ("num_volumes", "volume_centers", "volume_dims", "volume_quats"):
                out[name] = nv[name][0]
        out["scene_id"] = self.array("scene_id")[int(scene_row)]
        out["num_cuboids"] = self.array("num_cuboids")[int(scene_row)]
        out["num_cylinders"] = self.array("num_cylinders")[int(scene_row)]
        return out

    def read_index(self, columns: Sequence[str] | None = None) -> pa.Table:
        """The shard's index rows (all attempted problems); columns added since (DEFAULTED_COLUMNS)
        read as their default in older shards."""
        return _read_rows(self._location, self.entry.index_path, list(columns) if columns else None)


class Dataset:
    """A dataset opened read-only.

    Attributes:
        location: where it lives.
        manifest: the manifest read at open time (call `refresh()` to see newer commits).
    """

    def __init__(self, location: Location, manifest: Manifest):
        self.location = location
        self.manifest = manifest

    @property
    def schema_version(self) -> int:
        return self.manifest.schema_version

    @property
    def job(self) -> dict:
        """The job config recorded in the manifest."""
        return dict(self.manifest.job)

    def refresh(self) -> Dataset:
        """Re-read the manifest (a running job commits more shards)."""
        self.manifest = _read_manifest(self.location)
        return self

    def shards(self, split: str | None = None) -> list[ShardEntry]:
        """Committed shards (of one split), sorted by id."""
        out = [s for s in self.manifest.shards if split is None or s.split == split]
        return sorted(out, key=lambda s: s.id)

    def shard(self, shard_id: str) -> ShardEntry:
        for s in self.manifest.shards:
            if s.id == shard_id:
                return s
        raise KeyError(f"shard {shard_id!r} is not committed in {self.location.url}")

    def open_shard(self, entry: ShardEntry | str) -> Shard:
        """Open a shard lazily (by entry or id)."""
        return Shard(self.location, self.shard(entry) if isinstance(entry, str) else entry)

    def read_index(self, columns: Sequence[str] | None = None, split: str | None = None) -> pa.Table:
        """Index rows of the committed shards (of one split).

        Reads index.parquet when it lists exactly the committed shards, otherwise concatenates the
        per-shard Parquet files (e.g. while a job is still running).
        """
        cols = list(columns) if columns else None
        read_cols = None if cols is None else sorted(set(cols) | ({"split"} if split else set()), key=cols_order)
        entries = self.shards(split)
        if self._index_is_current():
            table = _read_rows(self.location, INDEX_PATH, read_cols)
        elif entries:
            table = pa.concat_tables([_read_rows(self.location, e.index_path, read_cols)
                                      .replace_schema_metadata(None) for e in entries])
        else:
            schema = index_schema()
            table = schema.empty_table() if read_cols is None else pa.schema(
                [schema.field(c) for c in read_cols]).empty_table()
        if split is not None:
            table = table.filter(pc.equal(table["split"], split))
        if cols is not None:
            table = table.select(cols)
        return table.replace_schema_metadata(None)

    def _index_is_current(self) -> bool:
        if not self.location.exists(INDEX_PATH):
            return False
        try:
            meta = self.location.parquet_metadata(INDEX_PATH).metadata or {}
            listed = json.loads(meta.get(INDEX_SHARDS_KEY, b"null"))
        except (OSError, ValueError, pa.ArrowException):
            return False
        return isinstance(listed, list) and set(listed) == self.manifest.shard_ids()

    def trajectory(self, shard_id: str, row: int) -> np.ndarray:
        """One trajectory (50, 7) float32 by (shard, row) as given in the index."""
        return self.open_shard(shard_id).trajectory(row)


def _read_rows(location: Location, rel: str, columns: list[str] | None) -> pa.Table:
    """Index rows of one Parquet file; a column of DEFAULTED_COLUMNS the file lacks (an older
    dataset) is filled with its default (finger_width_m: 0.025), so old datasets read as before."""
    wanted = [c for c in DEFAULTED_COLUMNS if columns is None or c in columns]
    if columns is not None and wanted:
        present = set(location.parquet_metadata(rel).names)
        table = location.read_parquet(rel, columns=[c for c in columns if c in present or c not in DEFAULTED_COLUMNS])
    else:
        table = location.read_parquet(rel, columns=columns)
    for name in wanted:
        if name not in table.column_names:
            table = table.append_column(name, pa.array([DEFAULTED_COLUMNS[name]] * table.num_rows, type=pa.float32()))
    return table if columns is None else table.select(columns)


def cols_order(name: str) -> int:
    """Sort key putting columns in index-schema order."""
    names = index_schema().names
    return names.index(name) if name in names else len(names)


def _read_manifest(location: Location) -> Manifest:
    if not location.exists(MANIFEST_PATH):
        what = "does not exist" if not location.exists("") else f"has no {MANIFEST_PATH}"
        raise DatasetNotFoundError(f"{location.url} {what}: not an mpigen dataset")
    return Manifest.loads(location.read_bytes(MANIFEST_PATH), where=location.path(MANIFEST_PATH))


def open_dataset(path_or_url: str | os.PathLike, storage_options: dict | None = None) -> Dataset:
    """Open a dataset read-only.

    Raises:
        DatasetNotFoundError: no manifest (or not an mpigen one) at `path_or_url`.
        SchemaVersionError: written with a schema version this code does not read.
    """
    location = Location(path_or_url, storage_options)
    return Dataset(location, _read_manifest(location))
