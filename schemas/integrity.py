"""Integrity checks of committed shards: files vs manifest digests, arrays vs the format.

Each check returns Findings (empty: fine) naming the file or the chunk at fault, so `mpigen
validate` can report every problem instead of stopping at the first.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.arrays import ARRAYS
from schemas.manifest import ShardEntry
from schemas.storage import Location, digest


@dataclass(frozen=True)
class Finding:
    """One problem: `where` is a dataset-relative path (plus a chunk when known)."""

    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


def check_files(location: Location, entry: ShardEntry) -> list[Finding]:
    """Every file the entry lists exists and has its recorded digest; no chunk file is unlisted."""
    out: list[Finding] = []
    if not location.isdir(entry.path):
        return [Finding(entry.path, f"shard {entry.id} is in the manifest but its folder is missing")]
    expected: dict[str, str] = dict(entry.files)
    for name, arr in entry.arrays.items():
        for rel, d in arr.files.items():
            expected[f"{entry.path}/{name}/{rel}"] = d
    present = {f"{entry.path}/{k}": v for k, v in location.file_digests(entry.path).items()}
    if location.exists(entry.index_path):
        present[entry.index_path] = digest(location.read_bytes(entry.index_path))
    for rel, d in sorted(expected.items()):
        if rel not in present:
            out.append(Finding(rel, "missing (listed in the manifest)"))
        elif present[rel] != d:
            out.append(Finding(rel, f"checksum mismatch: manifest {d}, file {present[rel]}"))
    for rel in sorted(set(present) - set(expected)):
        out.append(Finding(rel, "file not listed in the manifest"))
    return out


def check_arrays(location: Location, entry: ShardEntry) -> list[Finding]:
    """Every array exists with the format's dtype, the manifest's shape, and decodes chunk by chunk.

    An optional array (the support volumes, `ArraySpec.required` False) may be absent when the
    manifest entry does not list it either (a shard written before those arrays existed)."""
    import zarr

    out: list[Finding] = []
    try:
        group = zarr.open_group(store=location.zarr_store(entry.path, read_only=True), mode="r", zarr_format=3)
    except Exception as exc:  # noqa: BLE001 - report any failure to open as a finding
        return [Finding(entry.path, f"cannot open Zarr group: {type(exc).__name__}: {exc}")]
    for name, spec in ARRAYS.items():
        where = f"{entry.path}/{name}"
        try:
            arr = group[name]
        except KeyError:
            if spec.required or name in entry.arrays:
                out.append(Finding(where, "array missing"))
            continue
        if str(arr.dtype) != spec.dtype:
            out.append(Finding(where, f"dtype {arr.dtype}, format says {spec.dtype}"))
        if not spec.tail_matches(tuple(arr.shape)):
            out.append(Finding(where, f"shape {arr.shape} does not match (rows, {spec.tail})"))
        recorded = entry.arrays.get(name)
        if recorded is not None and tuple(arr.shape) != tuple(recorded.shape):
            out.append(Finding(where, f"shape {arr.shape}, manifest says {recorded.shape}"))
        rows = arr.shape[0] if arr.ndim else 0
        step = arr.chunks[0] if arr.ndim else 1
        for k, start in enumerate(range(0, rows, step)):
            try:
                arr[start:start + step]
            except Exception as exc:  # noqa: BLE001 - a corrupt chunk raises codec-specific errors
                out.append(Finding(f"{where} chunk {k} (rows {start}..{min(rows, start + step) - 1})",
                                   f"unreadable: {type(exc).__name__}: {exc}"))
    return out
