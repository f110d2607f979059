"""manifest.json: the dataset's table of contents and its commit log.

A shard exists for readers exactly when the manifest lists it. The writer adds one ShardEntry per
committed shard and rewrites the file atomically (temporary file + os.replace locally; a single
object PUT on object stores), so a reader sees the old or the new manifest, never a mix.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from schemas.exceptions import DatasetNotFoundError, SchemaError, SchemaVersionError
from schemas.version import CHECKSUM_ALGORITHM, FORMAT_NAME, READABLE_VERSIONS, SCHEMA_VERSION


@dataclass(frozen=True)
class ArrayEntry:
    """One array of a committed shard.

    Attributes:
        shape: full shape.
        dtype: numpy dtype string.
        files: path relative to the array's folder -> checksum (CHECKSUM_ALGORITHM hex) of the
            stored bytes; covers the array's zarr.json and each chunk/shard file.
    """

    shape: tuple[int, ...]
    dtype: str
    files: Mapping[str, str]

    def to_json(self) -> dict:
        return {"shape": list(self.shape), "dtype": self.dtype, "files": dict(sorted(self.files.items()))}

    @classmethod
    def from_json(cls, d: Mapping) -> ArrayEntry:
        return cls(shape=tuple(int(x) for x in d["shape"]), dtype=str(d["dtype"]), files=dict(d["files"]))


@dataclass(frozen=True)
class ShardEntry:
    """One committed shard.

    Attributes:
        id: shard id (`<split>-<number>`).
        split: train | val | test.
        path: relative path of the Zarr group.
        index_path: relative path of the shard's Parquet rows.
        num_scenes: scene rows (s).
        num_problems: index rows (attempted problems).
        num_trajectories: trajectory rows (n, accepted problems).
        arrays: name -> ArrayEntry.
        files: other files of the shard (group zarr.json, the Parquet rows) -> checksum; keys
            relative to the dataset root.
        info: free-form facts written by the producer (e.g. scene indices, failed scenes).
    """

    id: str
    split: str
    path: str
    index_path: str
    num_scenes: int
    num_problems: int
    num_trajectories: int
    arrays: Mapping[str, ArrayEntry]
    files: Mapping[str, str]
    info: Mapping = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "id": self.id, "split": self.split, "path": self.path, "index_path": self.index_path,
            "num_scenes": self.num_scenes, "num_problems": self.num_problems,
            "num_trajectories": self.num_trajectories,
            "arrays": {k: v.to_json() for k, v in sorted(self.arrays.items())},
            "files": dict(sorted(self.files.items())), "info": dict(self.info),
        }

    @classmethod
    def from_json(cls, d: Mapping) -> ShardEntry:
        return cls(
            id=str(d["id"]), split=str(d["split"]), path=str(d["path"]), index_path=str(d["index_path"]),
            num_scenes=int(d["num_scenes"]), num_problems=int(d["num_problems"]),
            num_trajectories=int(d["num_trajectories"]),
            arrays={k: ArrayEntry.from_json(v) for k, v in d["arrays"].items()},
            files=dict(d["files"]), info=dict(d.get("info", {})),
        )


@dataclass(frozen=True)
class IndexEntry:
    """The checksum of index.parquet as last written, and the shards it covers.

    index.parquet is rewritten after shards commit, so it covers the committed shards only when
    `shards` equals them; otherwise it is an older index (a job running or killed) and readers use
    the per-shard Parquet files. Manifests written before this entry existed have none (validate
    then prints a WARN line and `--repair` or `generate --resume` adds it).

    Attributes:
        path: relative path (INDEX_PATH).
        checksum: CHECKSUM_ALGORITHM hex digest of the file's bytes.
        shards: ids of the shards whose rows it holds, sorted.
        num_rows: its rows.
    """

    path: str
    checksum: str
    shards: tuple[str, ...]
    num_rows: int

    def to_json(self) -> dict:
        return {"path": self.path, "checksum": self.checksum, "shards": list(self.shards), "num_rows": self.num_rows}

    @classmethod
    def from_json(cls, d: Mapping) -> IndexEntry:
        return cls(path=str(d["path"]), checksum=str(d["checksum"]), shards=tuple(str(x) for x in d["shards"]),
                   num_rows=int(d["num_rows"]))


@dataclass(frozen=True)
class Manifest:
    """The whole manifest.json.

    Attributes:
        job: the job config that produced the dataset (plain JSON values).
        shards: committed shards in commit order.
        schema_version: SCHEMA_VERSION of the writer.
        format: FORMAT_NAME.
        checksum_algorithm: CHECKSUM_ALGORITHM.
        created_by: producer name and version.
        index: checksum of index.parquet and the shards it covers (None: a manifest written before
            index checksums existed, or no index written yet).
    """

    job: Mapping
    shards: tuple[ShardEntry, ...] = ()
    schema_version: int = SCHEMA_VERSION
    format: str = FORMAT_NAME
    checksum_algorithm: str = CHECKSUM_ALGORITHM
    created_by: str = ""
    index: IndexEntry | None = None

    def with_index(self, entry: IndexEntry) -> Manifest:
        """A new manifest recording index.parquet's checksum."""
        return replace(self, index=entry)

    def without_shards(self, ids) -> Manifest:
        """A new manifest in which the shards `ids` are no longer committed (to regenerate them)."""
        drop = set(ids)
        return replace(self, shards=tuple(s for s in self.shards if s.id not in drop))

    def index_covers_shards(self) -> bool:
        """Whether the recorded index checksum is for exactly the committed shards."""
        return self.index is not None and set(self.index.shards) == self.shard_ids()

    def with_shard(self, entry: ShardEntry) -> Manifest:
        """A new manifest with `entry` committed (replacing an entry with the same id)."""
        return replace(self, shards=tuple(s for s in self.shards if s.id != entry.id) + (entry,))

    def shard_ids(self) -> set[str]:
        return {s.id for s in self.shards}

    def counts(self) -> dict[str, int]:
        """Total scenes, problems and trajectories over committed shards."""
        return {
            "shards": len(self.shards),
            "scenes": sum(s.num_scenes for s in self.shards),
            "problems": sum(s.num_problems for s in self.shards),
            "trajectories": sum(s.num_trajectories for s in self.shards),
        }

    def to_json(self) -> dict:
        d = {
            "format": self.format, "schema_version": self.schema_version,
            "checksum_algorithm": self.checksum_algorithm, "created_by": self.created_by,
            "job": dict(self.job), "counts": self.counts(),
        }
        if self.index is not None:
            d["index"] = self.index.to_json()
        d["shards"] = [s.to_json() for s in self.shards]
        return d

    def dumps(self) -> bytes:
        """JSON text: the header keys indented, one compact line per shard entry."""
        d = self.to_json()
        shards = d.pop("shards")
        head = json.dumps(d, indent=1)[:-2]  # drop the closing "\n}"
        lines = ",\n  ".join(json.dumps(s, separators=(",", ":")) for s in shards)
        body = f',\n "shards": [\n  {lines}\n ]\n}}\n' if shards else ',\n "shards": []\n}\n'
        return (head + body).encode()

    @classmethod
    def loads(cls, data: bytes, where: str = "manifest.json") -> Manifest:
        """Parse a manifest.

        Raises:
            DatasetNotFoundError: not JSON or not an mpigen manifest.
            SchemaVersionError: a schema version this code does not read.
            SchemaError: a malformed entry.
        """
        try:
            d = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetNotFoundError(f"{where} is not JSON ({exc}); not an mpigen dataset") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise DatasetNotFoundError(f"{where} is not an mpigen dataset manifest (format != {FORMAT_NAME!r})")
        version = d.get("schema_version")
        if version not in READABLE_VERSIONS:
            raise SchemaVersionError(version, READABLE_VERSIONS, where)
        try:
            return cls(
                job=dict(d.get("job", {})), shards=tuple(ShardEntry.from_json(s) for s in d.get("shards", [])),
                schema_version=int(version), format=d["format"],
                checksum_algorithm=str(d.get("checksum_algorithm", CHECKSUM_ALGORITHM)),
                created_by=str(d.get("created_by", "")),
                index=IndexEntry.from_json(d["index"]) if d.get("index") is not None else None,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise SchemaError(f"{where}: malformed shard entry ({type(exc).__name__}: {exc})") from None
