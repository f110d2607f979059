"""Where a dataset lives: a local directory or an fsspec URL (file://, memory://, s3://, gs://).

Local paths (and file:// URLs) get real atomic renames and fsynced files. Other filesystems
have no rename: objects are written at their final key and the manifest entry is the commit point
(a reader only looks at what the manifest lists).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid

import fsspec
from fsspec.implementations.local import LocalFileSystem

from schemas.layout import TEMP_PREFIX

_DIGEST_BYTES = 16  # blake2b-128


def digest(data: bytes) -> str:
    """CHECKSUM_ALGORITHM digest of `data` (hex)."""
    return hashlib.blake2b(data, digest_size=_DIGEST_BYTES).hexdigest()


class Location:
    """The root of a dataset, with the few file operations the writer and reader need.

    Args:
        path_or_url: a directory path or an fsspec URL.
        storage_options: keyword arguments of the fsspec filesystem (credentials, endpoint...).
    """

    def __init__(self, path_or_url: str | os.PathLike, storage_options: dict | None = None):
        text = os.fspath(path_or_url)
        fs, root = fsspec.core.url_to_fs(text, **(storage_options or {}))
        self.url = text
        self.fs = fs
        self.is_local = isinstance(fs, LocalFileSystem)
        self.root = os.path.abspath(root) if self.is_local else root.rstrip("/")
        self.storage_options = dict(storage_options or {})

    def __repr__(self) -> str:
        return f"Location({self.url!r})"

    def path(self, rel: str = "") -> str:
        """Full path (local) or key (fsspec) of `rel`."""
        if not rel:
            return self.root
        return os.path.join(self.root, rel) if self.is_local else f"{self.root}/{rel}"

    def exists(self, rel: str) -> bool:
        p = self.path(rel)
        return os.path.exists(p) if self.is_local else self.fs.exists(p)

    def isdir(self, rel: str) -> bool:
        p = self.path(rel)
        return os.path.isdir(p) if self.is_local else self.fs.isdir(p)

    def read_bytes(self, rel: str) -> bytes:
        p = self.path(rel)
        if self.is_local:
            with open(p, "rb") as f:
                return f.read()
        return self.fs.cat_file(p)

    def makedirs(self, rel: str = "") -> None:
        p = self.path(rel)
        if self.is_local:
            os.makedirs(p, exist_ok=True)
        else:
            self.fs.makedirs(p, exist_ok=True)

    def listdir(self, rel: str = "") -> list[str]:
        """Names (not paths) directly under `rel`; [] if it does not exist."""
        p = self.path(rel)
        if self.is_local:
            return sorted(os.listdir(p)) if os.path.isdir(p) else []
        if not self.fs.exists(p):
            return []
        return sorted(os.path.basename(x.rstrip("/")) for x in self.fs.ls(p, detail=False))

    def remove(self, rel: str) -> None:
        """Delete a file or a folder tree (missing: no-op)."""
        p = self.path(rel)
        if self.is_local:
            if os.path.isdir(p) and not os.path.islink(p):
                shutil.rmtree(p, ignore_errors=True)
            elif os.path.lexists(p):
                os.remove(p)
        elif self.fs.exists(p):
            self.fs.rm(p, recursive=True)

    def write_atomic(self, rel: str, data: bytes) -> None:
        """Write a file so a reader sees the old content or the new, never a part.

        Locally: a temporary sibling, fsync, os.replace. Object stores: one PUT (atomic per object).
        """
        p = self.path(rel)
        if not self.is_local:
            self.fs.pipe_file(p, data)
            return
        parent = os.path.dirname(p)
        os.makedirs(parent, exist_ok=True)
        tmp = os.path.join(parent, f"{TEMP_PREFIX}{uuid.uuid4().hex}-{os.path.basename(p)}")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, p)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
        _fsync_dir(parent)

    def rename(self, src_rel: str, dst_rel: str) -> None:
        """Atomic rename (local only): the destination must not exist."""
        if not self.is_local:
            raise RuntimeError("Internal error: rename on a non-local filesystem")
        src, dst = self.path(src_rel), self.path(dst_rel)
        if os.path.exists(dst):
            raise FileExistsError(dst)
        os.rename(src, dst)
        _fsync_dir(os.path.dirname(dst))

    def temp_name(self, rel: str) -> str:
        """A sibling of `rel` under a temporary (uncommitted) name."""
        head, tail = os.path.split(rel)
        name = f"{TEMP_PREFIX}{uuid.uuid4().hex[:12]}-{tail}"
        return f"{head}/{name}" if head else name

    def file_digests(self, rel: str) -> dict[str, str]:
        """Digest of every file under folder `rel`, keyed by path relative to `rel` ('/' separated)."""
        base = self.path(rel)
        out: dict[str, str] = {}
        if self.is_local:
            for dirpath, _dirs, files in os.walk(base):
                for name in files:
                    full = os.path.join(dirpath, name)
                    with open(full, "rb") as f:
                        out[os.path.relpath(full, base).replace(os.sep, "/")] = digest(f.read())
        else:
            for full in self.fs.find(base):
                out[full[len(base):].lstrip("/")] = digest(self.fs.cat_file(full))
        return dict(sorted(out.items()))

    def zarr_store(self, rel: str, read_only: bool):
        """A zarr v3 store rooted at `rel`."""
        from zarr.storage import FsspecStore, LocalStore

        if self.is_local:
            return LocalStore(self.path(rel), read_only=read_only)
        protocol = self.fs.protocol if isinstance(self.fs.protocol, str) else self.fs.protocol[0]
        return FsspecStore.from_url(f"{protocol}://{self.path(rel)}", read_only=read_only,
                                    storage_options=self.storage_options or None)

    def read_parquet(self, rel: str, columns: list[str] | None = None):
        import pyarrow.parquet as pq

        if self.is_local:
            return pq.read_table(self.path(rel), columns=columns)
        with self.fs.open(self.path(rel), "rb") as f:
            return pq.read_table(f, columns=columns)

    def parquet_metadata(self, rel: str):
        """The Arrow schema (with key-value metadata) of a Parquet file, without reading its rows."""
        import pyarrow.parquet as pq

        if self.is_local:
            return pq.read_schema(self.path(rel))
        with self.fs.open(self.path(rel), "rb") as f:
            return pq.read_schema(f)


def parquet_bytes(table) -> bytes:
    """Serialise an Arrow table to Parquet bytes (zstd, dictionary-encoded strings)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd", compression_level=6)
    return sink.getvalue().to_pybytes()


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
