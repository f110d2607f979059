"""Writing a dataset: shards committed atomically, one at a time, into manifest.json.

Commit protocol (local filesystem):
 1. the shard's Zarr group and Parquet rows are written under temporary names (`.tmp-...`);
 2. their files are checksummed;
 3. each is renamed to its final name (`shards/<id>.zarr`, `shards/<id>.parquet`);
 4. manifest.json is rewritten with the new entry (temporary file + fsync + os.replace).
Step 4 is the commit point: a reader lists shards from the manifest only, so a crash anywhere
before it leaves nothing visible, and the next writer deletes the leftovers. On object stores
(no rename) steps 1 and 3 write the final keys directly; step 4 (one PUT) is still the commit point.

Only one writer may work on a dataset at a time (the job driver).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import pyarrow as pa

from schemas.arrays import ARRAYS, chunking_for, codecs_for
from schemas.exceptions import DatasetExistsError
from schemas.index import conform, index_schema
from schemas.layout import (INDEX_PATH, MANIFEST_PATH, SHARDS_DIR, TEMP_PREFIX, shard_group_path,
                            shard_index_path)
from schemas.manifest import ArrayEntry, IndexEntry, Manifest, ShardEntry
from schemas.shard import ShardData
from schemas.storage import Location, digest, parquet_bytes
from schemas.version import FORMAT_NAME, SCHEMA_VERSION


def _created_by() -> str:
    from core import __version__

    return f"mpigen {__version__}"


def first_difference(a: Mapping, b: Mapping, prefix: str = "") -> str | None:
    """Dotted name of the first key where two JSON-like mappings differ (None: equal)."""
    for key in sorted(set(a) | set(b)):
        name = f"{prefix}{key}"
        if key not in a or key not in b:
            return name
        va, vb = a[key], b[key]
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            sub = first_difference(va, vb, name + ".")
            if sub:
                return sub
        elif va != vb:
            return name
    return None


def write_shard_group(location: Location, rel: str, data: ShardData) -> None:
    """Write `data`'s arrays as a Zarr v3 group at `rel` (which must not exist)."""
    import zarr

    c = data.arrays["cuboid_centers"].shape[1]
    y = data.arrays["cylinder_centers"].shape[1]
    attrs = {"mpigen": {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION, "shard_id": data.shard_id,
                        "split": data.split, "num_trajectories": data.num_trajectories,
                        "num_scenes": data.num_scenes, "num_cuboids": c, "num_cylinders": y,
                        "num_volumes": data.num_volumes}}
    store = location.zarr_store(rel, read_only=False)
    group = zarr.open_group(store=store, mode="w-", zarr_format=3, attributes=attrs)
    for name, spec in ARRAYS.items():
        values = data.arrays[name]
        arr = group.create_array(name, shape=values.shape, dtype=spec.dtype, fill_value=0,
                                 config={"write_empty_chunks": True},
                                 attributes={"doc": spec.doc, "axis": spec.axis},
                                 **chunking_for(spec, values.shape), **codecs_for(spec))
        if values.size:
            arr[...] = values
    store.close()


class DatasetWriter:
    """Writes shards of one dataset and commits them to its manifest.

    Args:
        path_or_url: dataset root (directory or fsspec URL); created if absent.
        job: the job config (JSON values) recorded in the manifest.
        resume: continue a dataset that already has committed shards (its job must equal `job`).
        storage_options: fsspec filesystem options.

    Raises:
        DatasetExistsError: committed shards exist and `resume` is False, the job differs on
            resume, or the path is a non-empty folder that is not a dataset.
        SchemaVersionError: the existing dataset has another schema version.
    """

    def __init__(self, path_or_url: str | os.PathLike, job: Mapping, *, resume: bool = False,
                 storage_options: dict | None = None):
        self.location = Location(path_or_url, storage_options)
        job = dict(job)
        loc = self.location
        if loc.exists(MANIFEST_PATH):
            manifest = Manifest.loads(loc.read_bytes(MANIFEST_PATH), where=loc.path(MANIFEST_PATH))
            if manifest.shards and not resume:
                raise DatasetExistsError(
                    f"{loc.url} already holds a dataset with {len(manifest.shards)} committed shards: "
                    f"pass --resume to continue it, or choose another --out")
            if manifest.shards:
                diff = first_difference(manifest.job, job)
                if diff is not None:
                    raise DatasetExistsError(
                        f"cannot resume {loc.url}: job config field {diff!r} differs from the one in its "
                        f"manifest; resume with the same config and seed, or choose another --out")
            else:
                manifest = Manifest(job=job, created_by=_created_by())
        else:
            entries = [n for n in loc.listdir() if not n.startswith(".")]
            if entries:
                raise DatasetExistsError(
                    f"{loc.url} is a non-empty folder without {MANIFEST_PATH}: not an mpigen dataset; "
                    f"choose another --out")
            manifest = Manifest(job=job, created_by=_created_by())
        self.manifest = manifest
        self._creating = not loc.exists(MANIFEST_PATH)
        self.removed = self._clean()

    # ------------------------------------------------------------------ state
    def committed(self) -> set[str]:
        """Ids of the committed shards."""
        return self.manifest.shard_ids()

    def _clean(self) -> list[str]:
        """Delete temporary names and shard files the manifest does not list; return what went."""
        loc = self.location
        keep = set()
        for s in self.manifest.shards:
            keep.add(os.path.basename(s.path))
            keep.add(os.path.basename(s.index_path))
        removed = []
        for name in loc.listdir(SHARDS_DIR):
            if name not in keep:
                loc.remove(f"{SHARDS_DIR}/{name}")
                removed.append(f"{SHARDS_DIR}/{name}")
        for name in loc.listdir():
            if name.startswith(TEMP_PREFIX):
                loc.remove(name)
                removed.append(name)
        return removed

    def _write_manifest(self) -> None:
        self.location.write_atomic(MANIFEST_PATH, self.manifest.dumps())

    def start(self) -> None:
        """Write the manifest (zero shards) so the folder is a dataset from now on."""
        self.location.makedirs(SHARDS_DIR)
        if self._creating or not self.manifest.shards:
            self._write_manifest()
            self._creating = False

    # ------------------------------------------------------------------ commit
    def write_shard(self, data: ShardData) -> ShardEntry:
        """Write one shard and commit it (see the module docstring for the protocol).

        Raises:
            DatasetExistsError: the shard id is already committed.
        """
        loc = self.location
        if data.shard_id in self.committed():
            raise DatasetExistsError(f"shard {data.shard_id} is already committed in {loc.url}")
        self.start()
        group_rel, index_rel = shard_group_path(data.shard_id), shard_index_path(data.shard_id)
        for rel in (group_rel, index_rel):  # uncommitted leftovers of an earlier attempt
            loc.remove(rel)
        rows = data.index.replace_schema_metadata(index_schema().metadata)
        pbytes = parquet_bytes(rows)
        if loc.is_local:
            tmp_group, tmp_index = loc.temp_name(group_rel), loc.temp_name(index_rel)
        else:
            tmp_group, tmp_index = group_rel, index_rel
        try:
            write_shard_group(loc, tmp_group, data)
            files = loc.file_digests(tmp_group)
            if loc.is_local:
                with open(loc.path(tmp_index), "wb") as f:
                    f.write(pbytes)
            else:
                loc.fs.pipe_file(loc.path(tmp_index), pbytes)
            if loc.is_local:
                loc.rename(tmp_index, index_rel)
                loc.rename(tmp_group, group_rel)
        except BaseException:
            if loc.is_local:
                loc.remove(tmp_group)
                loc.remove(tmp_index)
            raise
        entry = _entry(data, group_rel, index_rel, files, digest(pbytes))
        self.manifest = self.manifest.with_shard(entry)
        self._write_manifest()
        return entry

    def write_index(self) -> str:
        """(Re)build index.parquet from the committed shards' rows; returns its path."""
        shards = sorted(self.manifest.shards, key=lambda s: s.id)  # deterministic row order
        tables = [self.location.read_parquet(s.index_path) for s in shards]
        schema = index_schema(self.committed())
        # conform: rows of shards written before a column was added read as its default
        table = pa.concat_tables([conform(t) for t in tables]) if tables else schema.empty_table()
        data = parquet_bytes(table.replace_schema_metadata(schema.metadata))
        self.location.write_atomic(INDEX_PATH, data)
        # then its checksum into the manifest (a crash in between leaves an index the manifest does
        # not vouch for: validate warns, the next --resume rewrites both)
        self.manifest = self.manifest.with_index(IndexEntry(path=INDEX_PATH, checksum=digest(data),
                                                            shards=tuple(sorted(self.committed())),
                                                            num_rows=table.num_rows))
        self._write_manifest()
        return self.location.path(INDEX_PATH)


def _entry(data: ShardData, group_rel: str, index_rel: str, files: dict[str, str], index_digest: str) -> ShardEntry:
    arrays = {}
    for name in ARRAYS:
        prefix = name + "/"
        arrays[name] = ArrayEntry(shape=tuple(int(x) for x in data.arrays[name].shape),
                                  dtype=str(np.dtype(ARRAYS[name].dtype)),
                                  files={k[len(prefix):]: v for k, v in files.items() if k.startswith(prefix)})
    other = {f"{group_rel}/{k}": v for k, v in files.items() if "/" not in k}
    other[index_rel] = index_digest
    return ShardEntry(id=data.shard_id, split=data.split, path=group_rel, index_path=index_rel,
                      num_scenes=data.num_scenes, num_problems=data.num_problems,
                      num_trajectories=data.num_trajectories, arrays=arrays, files=other,
                      info=dict(data.info))
