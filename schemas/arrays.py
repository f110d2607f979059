"""Array names, dtypes, shapes, chunking and codecs of a shard group (Zarr v3).

Two row axes exist in a shard: one row per stored (accepted) trajectory (`n`) and one row per
scene (`s`). `C` and `Y` are the shard's padded cuboid and cylinder counts (the largest scene of
the shard, at least 1); padding rows have zero size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_TIMESTEPS = 50
DOF = 7

#: Axis names.
TRAJECTORY_AXIS = "trajectory"
SCENE_AXIS = "scene"


@dataclass(frozen=True)
class ArraySpec:
    """One array of a shard group.

    Attributes:
        name: the array's key in the group.
        dtype: numpy dtype string (little-endian on disk).
        axis: TRAJECTORY_AXIS (n rows) or SCENE_AXIS (s rows).
        tail: dimensions after the row axis; "C"/"Y" stand for the shard's padded counts.
        chunk_rows: rows per (inner) chunk.
        transpose: store each chunk as (rows, tail[1], tail[0]) (time series contiguous per joint).
        doc: meaning, units and frame.
    """

    name: str
    dtype: str
    axis: str
    tail: tuple[int | str, ...]
    chunk_rows: int
    doc: str
    transpose: bool = False

    def shape(self, rows: int, num_cuboids: int, num_cylinders: int) -> tuple[int, ...]:
        """Full shape for a shard with `rows` rows and padded counts C, Y."""
        sizes = {"C": num_cuboids, "Y": num_cylinders}
        return (int(rows), *(sizes[d] if isinstance(d, str) else d for d in self.tail))

    def tail_matches(self, shape: tuple[int, ...]) -> bool:
        """Whether `shape` (full) has this spec's fixed tail dimensions."""
        if len(shape) != 1 + len(self.tail):
            return False
        return all(isinstance(d, str) or d == s for d, s in zip(self.tail, shape[1:]))


TRAJECTORY_ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("trajectories", "float32", TRAJECTORY_AXIS, (NUM_TIMESTEPS, DOF), 16,
              "joint positions [rad], 50 steps evenly spaced in time", transpose=True),
    ArraySpec("problem_id", "int64", TRAJECTORY_AXIS, (), 4096,
              "problem id of the row (matches index.parquet's problem_id)"),
    ArraySpec("scene_row", "int32", TRAJECTORY_AXIS, (), 4096,
              "row of the scene arrays this trajectory belongs to"),
    ArraySpec("target_pose", "float32", TRAJECTORY_AXIS, (7,), 4096,
              "right_gripper target: xyz [m] + quaternion (w, x, y, z), robot base frame"),
)

SCENE_ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("scene_id", "int64", SCENE_AXIS, (), 4096, "scene id (schemas.ids.scene_id)"),
    ArraySpec("scene_index", "int64", SCENE_AXIS, (), 4096, "scene index within the job"),
    ArraySpec("num_cuboids", "int32", SCENE_AXIS, (), 4096, "real (unpadded) cuboid count"),
    ArraySpec("num_cylinders", "int32", SCENE_AXIS, (), 4096, "real (unpadded) cylinder count"),
    ArraySpec("cuboid_centers", "float32", SCENE_AXIS, ("C", 3), 256, "cuboid centres [m], base frame"),
    ArraySpec("cuboid_dims", "float32", SCENE_AXIS, ("C", 3), 256, "cuboid full side lengths [m]"),
    ArraySpec("cuboid_quats", "float32", SCENE_AXIS, ("C", 4), 256, "cuboid orientation (w, x, y, z)"),
    ArraySpec("cylinder_centers", "float32", SCENE_AXIS, ("Y", 3), 256, "cylinder centres [m], base frame"),
    ArraySpec("cylinder_radii", "float32", SCENE_AXIS, ("Y",), 256, "cylinder radii [m]"),
    ArraySpec("cylinder_heights", "float32", SCENE_AXIS, ("Y",), 256, "cylinder heights [m] along local z"),
    ArraySpec("cylinder_quats", "float32", SCENE_AXIS, ("Y", 4), 256, "cylinder orientation (w, x, y, z)"),
)

ARRAYS: dict[str, ArraySpec] = {a.name: a for a in TRAJECTORY_ARRAYS + SCENE_ARRAYS}

#: The obstacle arrays, in the order of robot.primitives.Obstacles.from_arrays' keyword arguments.
OBSTACLE_ARRAYS = ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers",
                   "cylinder_radii", "cylinder_heights", "cylinder_quats")

#: Blosc settings of every array (lossless): zstd level 5 with bit shuffle, then a CRC32C per chunk
#: so a corrupted chunk fails loudly on read.
BLOSC_CNAME = "zstd"
BLOSC_CLEVEL = 5
BLOSC_SHUFFLE = "bitshuffle"


def codecs_for(spec: ArraySpec) -> dict:
    """Keyword arguments (filters, compressors) for zarr.Group.create_array."""
    from zarr.codecs import BloscCodec, Crc32cCodec, TransposeCodec

    filters = []
    if spec.transpose and len(spec.tail) == 2:
        filters.append(TransposeCodec(order=(0, 2, 1)))
    compressors = [BloscCodec(cname=BLOSC_CNAME, clevel=BLOSC_CLEVEL, shuffle=BLOSC_SHUFFLE), Crc32cCodec()]
    return {"filters": filters, "compressors": compressors}


def chunking_for(spec: ArraySpec, shape: tuple[int, ...]) -> dict:
    """chunks/shards keyword arguments: inner chunks of `chunk_rows`, one Zarr shard per array
    (so each array of a shard group is one file) when it holds more than one chunk."""
    rows = shape[0]
    chunk = (spec.chunk_rows, *[max(1, d) for d in shape[1:]])
    if rows <= spec.chunk_rows:
        return {"chunks": (max(1, rows), *chunk[1:]), "shards": None}
    nchunks = -(-rows // spec.chunk_rows)
    return {"chunks": chunk, "shards": (nchunks * spec.chunk_rows, *chunk[1:])}


def empty_arrays(num_cuboids: int = 1, num_cylinders: int = 1) -> dict[str, np.ndarray]:
    """Zero-row arrays of every spec (a shard with no trajectories and no scenes)."""
    return {s.name: np.zeros(s.shape(0, num_cuboids, num_cylinders), dtype=s.dtype) for s in ARRAYS.values()}
