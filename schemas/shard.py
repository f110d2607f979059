"""The in-memory content of one shard (arrays + index rows) and its consistency checks."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas.arrays import ARRAYS, REQUIRED_ARRAYS, TRAJECTORY_AXIS, VOLUME_ARRAYS, no_volumes
from schemas.index import check_values, conform
from schemas.layout import SHARD_ID_PATTERN


@dataclass(frozen=True)
class ShardData:
    """Everything one shard holds, ready for the writer.

    Attributes:
        shard_id: `<split>-<number>`.
        split: train | val | test; every index row has this split.
        arrays: every array of schemas.arrays.ARRAYS (converted to its dtype); n trajectory rows,
            s scene rows. The support-volume arrays (schemas.arrays.VOLUME_ARRAYS) may be left out
            all together: they become `no_volumes(n, s)` (no trajectory has a volume).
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
        given = dict(self.arrays)
        unknown = set(given) - set(ARRAYS)
        missing = set(REQUIRED_ARRAYS) - set(given)
        vol_given = set(VOLUME_ARRAYS) & set(given)
        if vol_given and vol_given != set(VOLUME_ARRAYS):
            missing |= set(VOLUME_ARRAYS) - vol_given
        if unknown or missing:
            raise ValueError(f"shard arrays: missing {sorted(missing)}, unknown {sorted(unknown)}")
        if not vol_given:
            given.update(no_volumes(len(given["trajectories"]), len(given["scene_id"])))
        arrays = {}
        for name, spec in ARRAYS.items():
            a = np.ascontiguousarray(given[name])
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
        self._check_volumes(arrays)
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

    @property
    def num_volumes(self) -> int:
        """V, the padded support-volume count."""
        return int(self.arrays["volume_centers"].shape[1])

    def _check_volumes(self, arrays: dict) -> None:
        v = arrays["volume_centers"].shape[1]
        for name in ("volume_dims", "volume_quats", "negative_volumes"):
            if arrays[name].shape[1] != v:
                raise ValueError(f"array {name}: {arrays[name].shape[1]} volumes, volume_centers has {v}")
        if v < 1:
            raise ValueError("pad volume arrays to at least one (zero-size) row")
        nv = arrays["num_volumes"]
        if np.any((nv < 0) | (nv > v)):
            raise ValueError(f"array num_volumes must be in [0, {v}]")
        if np.any(arrays["volume_dims"] < 0):
            raise ValueError("array volume_dims must be >= 0 (full side lengths)")
        n = arrays["trajectories"].shape[0]
        if not n:
            return
        sr = np.clip(arrays["scene_row"].astype(np.int64), 0, max(0, len(nv) - 1))
        real = nv[sr] if len(nv) else np.zeros(n, np.int32)
        goal = arrays["goal_volume"]
        if np.any((goal < -1) | (goal >= real)):
            raise ValueError("array goal_volume must be -1 or a real volume row of the trajectory's scene")
        neg = arrays["negative_volumes"]
        if np.any(neg & (np.arange(v)[None, :] >= real[:, None])):
            raise ValueError("array negative_volumes marks a padding volume row")
        has = goal >= 0
        if np.any(neg[np.flatnonzero(has), goal[has]]):
            raise ValueError("array negative_volumes marks the trajectory's own goal volume")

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
