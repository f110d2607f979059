"""Typed records of a shard's rows, and the builder that stacks them into the shard's arrays.

A `SceneRecord` is one row of every scene-axis array (schemas.arrays.SCENE_ARRAYS) and a
`TrajectoryRecord` one row of every trajectory-axis array (TRAJECTORY_ARRAYS) but `scene_row`,
which the builder derives from the scene the trajectory belongs to. Their field names are the
array names, and their dtypes and tail shapes are the `ArraySpec`s': a record validates and casts
its values on construction, so a wrong dtype or shape fails where the record is made (the solver
child), not in the writer. A padded dimension ("C", "Y", "V") holds the record's own count (a
scene's cuboids, its volumes, ...): `stack_records` pads every record to the shard's largest with
the spec's `pad` value, as MosaicML Streaming's writers encode samples from their column spec.

Records cross process boundaries as plain arrays (`to_arrays` / `from_arrays`: {name: ndarray}),
so no class is pickled between processes that might run different code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from schemas.arrays import ARRAYS, SCENE_ARRAYS, TRAJECTORY_ARRAYS, ArraySpec

#: Trajectory-axis arrays the builder derives (not record fields): the row of the trajectory's scene.
DERIVED_ARRAYS = ("scene_row",)


def _conform(record, specs: Sequence[ArraySpec]) -> None:
    """Cast each field of `record` to its spec's dtype and check its tail shape; padded dimensions
    that share a symbol ("C", "Y", "V") must agree within the record.

    Raises:
        ValueError: a value cannot become its dtype, has the wrong rank or fixed dimension, or two
            arrays disagree on a padded count (names the field).
    """
    sizes: dict[str, tuple[int, str]] = {}
    for spec in specs:
        a = np.asarray(getattr(record, spec.name))
        if a.dtype != np.dtype(spec.dtype):
            if not np.can_cast(a.dtype, spec.dtype, casting="same_kind"):
                raise ValueError(f"{type(record).__name__}.{spec.name}: dtype {a.dtype} cannot become {spec.dtype}")
            a = a.astype(spec.dtype)
        if a.ndim != len(spec.tail) or not spec.tail_matches((0, *a.shape)):
            raise ValueError(f"{type(record).__name__}.{spec.name}: shape {a.shape} does not match {spec.tail}")
        for d, n in zip(spec.tail, a.shape):
            if isinstance(d, str):
                seen = sizes.setdefault(d, (n, spec.name))
                if seen[0] != n:
                    raise ValueError(f"{type(record).__name__}.{spec.name}: {n} rows along {d}, "
                                     f"{seen[1]} has {seen[0]}")
        object.__setattr__(record, spec.name, a)


class _Record:
    """Shared plumbing: the specs of the fields, and the plain-array form."""

    SPECS: tuple[ArraySpec, ...] = ()

    def __post_init__(self):
        _conform(self, self.SPECS)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """{prefix + array name: value} (for datagen.protocol frames)."""
        return {prefix + s.name: getattr(self, s.name) for s in self.SPECS}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = ""):
        """The record `to_arrays(prefix)` encoded (other keys of `arrays` are ignored).

        Raises:
            ValueError: a field is missing (names it) or invalid.
        """
        missing = [s.name for s in cls.SPECS if prefix + s.name not in arrays]
        if missing:
            raise ValueError(f"{cls.__name__}: arrays lack {[prefix + m for m in missing]}")
        return cls(**{s.name: arrays[prefix + s.name] for s in cls.SPECS})


@dataclass(frozen=True, eq=False)
class SceneRecord(_Record):
    """One scene of a shard: one row of every scene-axis array (see schemas/SCHEMA.md).

    Attributes:
        scene_id: schemas.ids.scene_id of the scene.
        scene_index: the scene's index within the job.
        num_cuboids, num_cylinders, num_volumes: real (unpadded) counts.
        cuboid_centers (C, 3) [m], cuboid_dims (C, 3) full side lengths [m], cuboid_quats (C, 4)
            (w, x, y, z); C >= num_cuboids (rows past it are zero-size padding).
        cylinder_centers (Y, 3) [m], cylinder_radii (Y,) [m], cylinder_heights (Y,) [m] along local
            z, cylinder_quats (Y, 4).
        volume_centers (V, 3) [m], volume_dims (V, 3) [m], volume_quats (V, 4): the support
            volumes; V may be 0 (tabletop). Everything in the robot base frame.
    """

    scene_id: int
    scene_index: int
    num_cuboids: int
    num_cylinders: int
    cuboid_centers: np.ndarray
    cuboid_dims: np.ndarray
    cuboid_quats: np.ndarray
    cylinder_centers: np.ndarray
    cylinder_radii: np.ndarray
    cylinder_heights: np.ndarray
    cylinder_quats: np.ndarray
    num_volumes: int
    volume_centers: np.ndarray
    volume_dims: np.ndarray
    volume_quats: np.ndarray

    SPECS = SCENE_ARRAYS


@dataclass(frozen=True, eq=False)
class TrajectoryRecord(_Record):
    """One stored (accepted) trajectory: one row of every trajectory-axis array but `scene_row`.

    Attributes:
        trajectories: (50, 7) joint positions [rad], 50 steps evenly spaced in time.
        problem_id: schemas.ids.problem_id (matches the index row).
        target_pose: (7,) right_gripper target reached: xyz [m] + quaternion (w, x, y, z), base frame.
        goal_volume: row of the scene's volume arrays of the goal's support volume; -1: none.
        negative_volumes: (V,) True at the scene's volume rows the final hand must not lie in
            (V: the scene's volume count).
    """

    trajectories: np.ndarray
    problem_id: int
    target_pose: np.ndarray
    goal_volume: int
    negative_volumes: np.ndarray

    SPECS = tuple(s for s in TRAJECTORY_ARRAYS if s.name not in DERIVED_ARRAYS)


def _stack(spec: ArraySpec, values: Sequence[np.ndarray], sizes: Mapping[str, int]) -> np.ndarray:
    """Rows `values` of one array stacked to (len(values), *tail), padded along C/Y/V with spec.pad."""
    shape = spec.shape(len(values), sizes["C"], sizes["Y"], sizes["V"])
    if not spec.padded:
        return np.stack(values).astype(spec.dtype, copy=False) if values else np.zeros(shape, spec.dtype)
    out = np.empty(shape, spec.dtype)
    out[...] = spec.pad
    for i, v in enumerate(values):
        out[(i, *(slice(0, n) for n in v.shape))] = v
    return out


def stack_records(scenes: Sequence[SceneRecord], trajectories: Sequence[TrajectoryRecord],
                  scene_rows: Sequence[int]) -> dict[str, np.ndarray]:
    """Every array of a shard group from its records (the input of schemas.shard.ShardData).

    Args:
        scenes: the shard's scenes, in scene-row order.
        trajectories: its stored trajectories, in trajectory-row order.
        scene_rows: per trajectory, the row in `scenes` of its scene.

    Returns:
        {array name: array} for every name of schemas.arrays.ARRAYS, each of its spec's dtype;
        C, Y and V are the largest counts of the records (at least 1), padding rows `spec.pad`.

    Raises:
        ValueError: `scene_rows` and `trajectories` differ in length, or a scene row is out of range.
    """
    if len(scene_rows) != len(trajectories):
        raise ValueError(f"{len(trajectories)} trajectories but {len(scene_rows)} scene rows")
    rows = np.asarray(scene_rows, np.int64)
    if len(rows) and (rows.min() < 0 or rows.max() >= len(scenes)):
        raise ValueError(f"scene rows must be in [0, {len(scenes)})")
    sizes = {"C": 1, "Y": 1, "V": 1}
    for spec in ARRAYS.values():
        records = scenes if spec in SCENE_ARRAYS else trajectories
        for d_i, d in enumerate(spec.tail):
            if isinstance(d, str) and spec.name not in DERIVED_ARRAYS:
                sizes[d] = max([sizes[d]] + [getattr(r, spec.name).shape[d_i] for r in records])
    out = {}
    for spec in SCENE_ARRAYS:
        out[spec.name] = _stack(spec, [getattr(r, spec.name) for r in scenes], sizes)
    for spec in TRAJECTORY_ARRAYS:
        if spec.name == "scene_row":
            out[spec.name] = rows.astype(spec.dtype)
        else:
            out[spec.name] = _stack(spec, [getattr(r, spec.name) for r in trajectories], sizes)
    return out


def record_fields(cls) -> tuple[str, ...]:
    """The dataclass field names of a record class (tests compare them with its SPECS)."""
    return tuple(f.name for f in fields(cls))
