"""Framed messages between a Ray task and its solver child process (no pickle).

A frame is: 4-byte little-endian length, a UTF-8 JSON header of that length, then the raw bytes of
each array the header lists under "arrays" ([{"name", "dtype", "shape"}], C order, little-endian).
Reads take a deadline (time.monotonic() seconds) and raise FrameTimeout when it passes, or
FrameEOF when the other side closed its end (it died).
"""

from __future__ import annotations

import json
import os
import select
import struct
import time
from collections.abc import Mapping

import numpy as np

_ALLOWED_DTYPES = {"float32", "float64", "int32", "int64", "bool"}


class FrameTimeout(Exception):
    """The deadline passed before a whole frame arrived."""


class FrameEOF(Exception):
    """The pipe closed (the peer exited or was killed)."""


def send(fd: int, header: Mapping, arrays: Mapping[str, np.ndarray] | None = None) -> None:
    """Write one frame to file descriptor `fd` (blocking)."""
    arrays = dict(arrays or {})
    head = dict(header)
    blobs = []
    specs = []
    for name, a in arrays.items():
        a = np.asarray(a)  # 0-d arrays stay 0-d (ascontiguousarray makes them 1-d); tobytes() is C order
        if a.dtype.name not in _ALLOWED_DTYPES:
            raise TypeError(f"array {name}: dtype {a.dtype} cannot be framed")
        a = a.astype(a.dtype.newbyteorder("<"), copy=False)
        specs.append({"name": name, "dtype": a.dtype.name, "shape": list(a.shape)})
        blobs.append(a.tobytes())
    head["arrays"] = specs
    text = json.dumps(head, allow_nan=True).encode()
    _write_all(fd, struct.pack("<I", len(text)) + text + b"".join(blobs))


def recv(fd: int, deadline: float | None = None) -> tuple[dict, dict[str, np.ndarray]]:
    """Read one frame; returns (header, arrays)."""
    (n,) = struct.unpack("<I", _read_exact(fd, 4, deadline))
    header = json.loads(_read_exact(fd, n, deadline))
    arrays = {}
    for spec in header.pop("arrays", []):
        dtype = spec["dtype"]
        if dtype not in _ALLOWED_DTYPES:
            raise ValueError(f"frame array {spec['name']}: dtype {dtype!r} not allowed")
        dt = np.dtype(dtype).newbyteorder("<")
        shape = tuple(int(x) for x in spec["shape"])
        count = int(np.prod(shape, dtype=np.int64))
        raw = _read_exact(fd, count * dt.itemsize, deadline)
        arrays[spec["name"]] = np.frombuffer(raw, dtype=dt).reshape(shape).astype(dt.newbyteorder("="))
    return header, arrays


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _read_exact(fd: int, n: int, deadline: float | None) -> bytes:
    chunks = []
    while n > 0:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise FrameTimeout()
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                raise FrameTimeout()
        chunk = os.read(fd, min(n, 1 << 20))
        if not chunk:
            raise FrameEOF()
        chunks.append(chunk)
        n -= len(chunk)
    return b"".join(chunks)
