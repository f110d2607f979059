"""The in-memory content of one shard (arrays + index rows) and its consistency checks."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas.arrays import ARRAYS, SCENE_AXIS, TRAJECTORY_AXIS
from schemas.index import check_values, conform
from schemas.layout import SHARD_ID_PATTERN


@dataclass(frozen=True)
class ShardData:
    """Everything one shard holds, ready for the writer.

    Attributes:
        shard_id: `<split>-<number>`.
        split: train | val | test; every index row has this split.
        arrays: every array of schemas.arrays.ARRAYS (converted to its dtype); n trajectory rows,
            s scene rows.
        index: the shard's index rows (schemas.index columns), accepted and rejected; accepted row
            `row` = k holds arrays[...][k] and the same problem_id.
        info: free-form JSON facts recorded in the manifest entry.

    Raises:
        ValueError: inconsistent arrays or rows (names the array or column).
    """

    shard_id: str
    split: str
    arrays: Mapping[str, np.ndarray]
    index: pa.Table
    info: Mapping = field(default_factory=dict)

    def __post_init__(self):
        m = SHARD_ID_PATTERN.match(self.shard_id)
        if not m or m.group(1) != self.split:
            raise ValueError(f"shard_id {self.shard_id!r} must be '<split>-NNNNNN' with split {self.split!r}")
        unknown = set(self.arrays) - set(ARRAYS)
        missing = set(ARRAYS) - set(self.arrays)
        if unknown or missing:
            raise ValueError(f"shard arrays: missing {sorted(missing)}, unknown {sorted(unknown)}")
        arrays = {}
        for name, spec in ARRAYS.items():
            a = np.ascontiguousarray(self.arrays[name])
            if a.dtype != np.dtype(spec.dtype):
                if not np.can_cast(a.dtype, spec.dtype, casting="same_kind"):
                    raise ValueError(f"array {name}: dtype {a.dtype} cannot become {spec.dtype}")
                a = a.astype(spec.dtype)
            if not spec.tail_matches(a.shape):
                raise ValueError(f"array {name}: shape {a.shape} does not match (rows, {spec.tail})")
            arrays[name] = a
        object.__setattr__(self, "arrays", arrays)
        n, s = self.num_trajectories, self.num_scenes
        for name, spec in ARRAYS.items():
            rows = n if spec.axis == TRAJECTORY_AXIS else s
            if arrays[name].shape[0] != rows:
                raise ValueError(f"array {name}: {arrays[name].shape[0]} rows, expected {rows}")
        c, y = arrays["cuboid_centers"].shape[1], arrays["cylinder_centers"].shape[1]
        for name in ("cuboid_dims", "cuboid_quats"):
            if arrays[name].shape[1] != c:
                raise ValueError(f"array {name}: {arrays[name].shape[1]} cuboids, cuboid_centers has {c}")
        for name in ("cylinder_radii", "cylinder_heights", "cylinder_quats"):
            if arrays[name].shape[1] != y:
                raise ValueError(f"array {name}: {arrays[name].shape[1]} cylinders, cylinder_centers has {y}")
        if c < 1 or y < 1:
            raise ValueError("pad cuboid and cylinder arrays to at least one (zero-size) row")
        object.__setattr__(self, "index", conform(self.index))
        self._check_index()

    @property
    def num_trajectories(self) -> int:
        return int(self.arrays["trajectories"].shape[0])

    @property
    def num_scenes(self) -> int:
        return int(self.arrays["scene_id"].shape[0])

    @property
    def num_problems(self) -> int:
        return int(self.index.num_rows)

    def _check_index(self) -> None:
        t = self.index
        problems = check_values(t)
        if problems:
            raise ValueError("; ".join(problems))
        if t.num_rows and pc.any(pc.not_equal(t["shard"], self.shard_id)).as_py():
            raise ValueError(f"index column shard must be {self.shard_id!r} in every row")
        if t.num_rows and pc.any(pc.not_equal(t["split"], self.split)).as_py():
            raise ValueError(f"index column split must be {self.split!r} in every row")
        pids = t["problem_id"].to_numpy()
        if len(np.unique(pids)) != len(pids):
            raise ValueError("index column problem_id has duplicates")
        accepted = t["accepted"].to_numpy(zero_copy_only=False)
        rows = t["row"].to_numpy()
        if np.any(rows[~accepted] != -1):
            raise ValueError("index column row must be -1 for rejected problems")
        acc_rows = rows[accepted]
        if sorted(acc_rows.tolist()) != list(range(self.num_trajectories)):
            raise ValueError(f"index rows of accepted problems must be 0..{self.num_trajectories - 1}, once each")
        if not np.array_equal(self.arrays["problem_id"][acc_rows], pids[accepted]):
            raise ValueError("array problem_id does not match the index's accepted rows")
        scene_rows = t["scene_row"].to_numpy()
        if np.any((scene_rows < 0) | (scene_rows >= self.num_scenes)):
            raise ValueError(f"index column scene_row must be in [0, {self.num_scenes})")
        sr = self.arrays["scene_row"]
        if np.any((sr < 0) | (sr >= max(self.num_scenes, 1))) and self.num_trajectories:
            raise ValueError(f"array scene_row must be in [0, {self.num_scenes})")
        if not np.array_equal(sr[acc_rows], scene_rows[accepted]):
            raise ValueError("array scene_row does not match the index's scene_row")
        scene_ids = self.arrays["scene_id"]
        if self.num_scenes and not np.array_equal(scene_ids[scene_rows], t["scene_id"].to_numpy()):
            raise ValueError("index column scene_id does not match array scene_id[scene_row]")
