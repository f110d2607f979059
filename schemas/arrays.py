"""Array names, dtypes, shapes, chunking and codecs of a shard group (Zarr v3).

Two row axes exist in a shard: one row per stored (accepted) trajectory (`n`) and one row per
scene (`s`). `C` and `Y` are the shard's padded cuboid and cylinder counts (the largest scene of
the shard, at least 1); padding rows have zero size. `V` is the shard's padded support-volume count
(the scene with most volumes, at least 1).

Support volumes (added within schema v1; `required=False`): shards written before them lack these
arrays and read as "no volumes" (schemas.reader.Shard.goal_volumes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_TIMESTEPS = 50
DOF = 7

#: Padding value of the orientation arrays: the identity quaternion (w, x, y, z).
IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)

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
        required: False for arrays added after the first v1 datasets (the support volumes): a shard
            without them is still valid and reads as `no_volumes` (no support volumes).
        pad: value of padding rows along "C"/"Y"/"V" (broadcast over the last axis): 0 (zero-size
            boxes, False masks) or the identity quaternion (1, 0, 0, 0) for the orientation arrays.
    """

    name: str
    dtype: str
    axis: str
    tail: tuple[int | str, ...]
    chunk_rows: int
    doc: str
    transpose: bool = False
    required: bool = True
    pad: float | tuple[float, ...] = 0.0

    def shape(self, rows: int, num_cuboids: int, num_cylinders: int, num_volumes: int = 1) -> tuple[int, ...]:
        """Full shape for a shard with `rows` rows and padded counts C, Y (and V)."""
        sizes = {"C": num_cuboids, "Y": num_cylinders, "V": num_volumes}
        return (int(rows), *(sizes[d] if isinstance(d, str) else d for d in self.tail))

    @property
    def padded(self) -> bool:
        """Whether a tail dimension is a padded count ("C", "Y" or "V")."""
        return any(isinstance(d, str) for d in self.tail)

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
    ArraySpec("goal_volume", "int32", TRAJECTORY_AXIS, (), 4096,
              "row (0..V-1) in the scene's volume arrays of the goal's support volume the final hand "
              "must lie in; -1: the goal has none (tabletop, neutral goals)", required=False),
    ArraySpec("negative_volumes", "bool", TRAJECTORY_AXIS, ("V",), 4096,
              "True at volume rows the final hand must not lie in (the other pockets / drawers)",
              required=False),
)

SCENE_ARRAYS: tuple[ArraySpec, ...] = (
    ArraySpec("scene_id", "int64", SCENE_AXIS, (), 4096, "scene id (schemas.ids.scene_id)"),
    ArraySpec("scene_index", "int64", SCENE_AXIS, (), 4096, "scene index within the job"),
    ArraySpec("num_cuboids", "int32", SCENE_AXIS, (), 4096, "real (unpadded) cuboid count"),
    ArraySpec("num_cylinders", "int32", SCENE_AXIS, (), 4096, "real (unpadded) cylinder count"),
    ArraySpec("cuboid_centers", "float32", SCENE_AXIS, ("C", 3), 256, "cuboid centres [m], base frame"),
    ArraySpec("cuboid_dims", "float32", SCENE_AXIS, ("C", 3), 256, "cuboid full side lengths [m]"),
    ArraySpec("cuboid_quats", "float32", SCENE_AXIS, ("C", 4), 256, "cuboid orientation (w, x, y, z)",
              pad=IDENTITY_QUAT),
    ArraySpec("cylinder_centers", "float32", SCENE_AXIS, ("Y", 3), 256, "cylinder centres [m], base frame"),
    ArraySpec("cylinder_radii", "float32", SCENE_AXIS, ("Y",), 256, "cylinder radii [m]"),
    ArraySpec("cylinder_heights", "float32", SCENE_AXIS, ("Y",), 256, "cylinder heights [m] along local z"),
    ArraySpec("cylinder_quats", "float32", SCENE_AXIS, ("Y", 4), 256, "cylinder orientation (w, x, y, z)",
              pad=IDENTITY_QUAT),
    ArraySpec("num_volumes", "int32", SCENE_AXIS, (), 4096, "real (unpadded) support-volume count",
              required=False),
    ArraySpec("volume_centers", "float32", SCENE_AXIS, ("V", 3), 256,
              "support volume (pocket / drawer interior) box centres [m], base frame", required=False),
    ArraySpec("volume_dims", "float32", SCENE_AXIS, ("V", 3), 256,
              "support volume full side lengths [m]; padding rows 0", required=False),
    ArraySpec("volume_quats", "float32", SCENE_AXIS, ("V", 4), 256,
              "support volume orientation (w, x, y, z); padding rows (1, 0, 0, 0)", required=False,
              pad=IDENTITY_QUAT),
)

ARRAYS: dict[str, ArraySpec] = {a.name: a for a in TRAJECTORY_ARRAYS + SCENE_ARRAYS}

#: Arrays every v1 shard has (the first v1 datasets wrote exactly these).
REQUIRED_ARRAYS: tuple[str, ...] = tuple(n for n, a in ARRAYS.items() if a.required)

#: The support-volume arrays (optional: absent in shards written before them = no volumes).
VOLUME_ARRAYS: tuple[str, ...] = ("goal_volume", "negative_volumes", "num_volumes", "volume_centers",
                                  "volume_dims", "volume_quats")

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


def no_volumes(num_trajectories: int, num_scenes: int) -> dict[str, np.ndarray]:
    """The volume arrays meaning "no support volumes" (V = 1 padding row): what a shard written
    before the volume arrays reads as."""
    return {
        "goal_volume": np.full(num_trajectories, -1, np.int32),
        "negative_volumes": np.zeros((num_trajectories, 1), bool),
        "num_volumes": np.zeros(num_scenes, np.int32),
        "volume_centers": np.zeros((num_scenes, 1, 3), np.float32),
        "volume_dims": np.zeros((num_scenes, 1, 3), np.float32),
        "volume_quats": np.tile(np.array([1, 0, 0, 0], np.float32), (num_scenes, 1, 1)),
    }
