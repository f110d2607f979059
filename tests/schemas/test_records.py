"""Typed shard records (schemas.records): fields are the ArraySpecs, records validate on
construction, and the builder stacks them into arrays the writer accepts (padding by spec)."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.arrays import ARRAYS, SCENE_ARRAYS, TRAJECTORY_ARRAYS
from schemas.index import rows_to_table
from schemas.records import DERIVED_ARRAYS, SceneRecord, TrajectoryRecord, record_fields, stack_records
from schemas.shard import ShardData


def _scene(i: int, cuboids: int, cylinders: int, volumes: int) -> SceneRecord:
    rng = np.random.default_rng(i)
    c, y = max(1, cuboids), max(1, cylinders)
    return SceneRecord(
        scene_id=1000 + i, scene_index=i, num_cuboids=cuboids, num_cylinders=cylinders,
        cuboid_centers=rng.uniform(-1, 1, (c, 3)), cuboid_dims=rng.uniform(0.1, 0.5, (c, 3)),
        cuboid_quats=np.tile([0.0, 1.0, 0.0, 0.0], (c, 1)), cylinder_centers=rng.uniform(-1, 1, (y, 3)),
        cylinder_radii=rng.uniform(0.05, 0.1, y), cylinder_heights=rng.uniform(0.1, 0.3, y),
        cylinder_quats=np.tile([0.0, 0.0, 1.0, 0.0], (y, 1)), num_volumes=volumes,
        volume_centers=rng.uniform(-1, 1, (volumes, 3)), volume_dims=rng.uniform(0.1, 0.3, (volumes, 3)),
        volume_quats=np.tile([0.0, 0.0, 0.0, 1.0], (volumes, 1)))


def _trajectory(pid: int, volumes: int, goal: int = -1) -> TrajectoryRecord:
    neg = np.ones(volumes, bool)
    if goal >= 0:
        neg[goal] = False
    return TrajectoryRecord(problem_id=pid, trajectories=np.full((50, 7), pid / 10.0), target_pose=np.arange(7.0),
                            goal_volume=goal, negative_volumes=neg)


def test_record_fields_are_the_array_specs():
    assert record_fields(SceneRecord) == tuple(s.name for s in SCENE_ARRAYS)
    assert record_fields(TrajectoryRecord) == tuple(s.name for s in TRAJECTORY_ARRAYS if s.name not in DERIVED_ARRAYS)
    assert set(record_fields(SceneRecord)) | set(record_fields(TrajectoryRecord)) | set(DERIVED_ARRAYS) == set(ARRAYS)


def test_record_casts_to_spec_dtypes():
    s = _scene(0, 2, 0, 3)
    assert s.cuboid_centers.dtype == np.float32 and s.scene_id.dtype == np.int64 and s.scene_id.shape == ()
    t = _trajectory(5, 3, goal=1)
    assert t.trajectories.dtype == np.float32 and t.goal_volume.dtype == np.int32 and t.negative_volumes.dtype == bool


@pytest.mark.parametrize("change, message", [
    ({"cuboid_dims": np.zeros((3, 2))}, r"SceneRecord.cuboid_dims: shape \(3, 2\) does not match \('C', 3\)"),
    ({"cuboid_quats": np.zeros((4, 4))}, r"SceneRecord.cuboid_quats: 4 rows along C, cuboid_centers has 2"),
    ({"num_cuboids": np.zeros(2, np.int32)}, r"SceneRecord.num_cuboids: shape \(2,\) does not match \(\)"),
    ({"scene_id": 1.5}, r"SceneRecord.scene_id: dtype float64 cannot become int64"),
])
def test_bad_scene_record_names_the_field(change, message):
    fields = _scene(0, 2, 1, 0).to_arrays()
    fields.update(change)
    with pytest.raises(ValueError, match=message):
        SceneRecord(**fields)


def test_arrays_round_trip_and_missing_field():
    t = _trajectory(7, 2, goal=0)
    back = TrajectoryRecord.from_arrays(t.to_arrays(prefix="forward."), prefix="forward.")
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(t.to_arrays().values(),
                                                                          back.to_arrays().values()))
    arrays = t.to_arrays()
    del arrays["target_pose"]
    with pytest.raises(ValueError, match=r"TrajectoryRecord: arrays lack \['target_pose'\]"):
        TrajectoryRecord.from_arrays(arrays)


def test_stack_pads_by_spec_and_derives_scene_rows():
    scenes = [_scene(0, 3, 0, 0), _scene(1, 1, 2, 4)]
    trajs = [_trajectory(1, 0), _trajectory(2, 4, goal=2), _trajectory(3, 4)]
    arrays = stack_records(scenes, trajs, [0, 1, 1])
    assert set(arrays) == set(ARRAYS)
    assert all(arrays[n].dtype == np.dtype(s.dtype) for n, s in ARRAYS.items())
    assert arrays["cuboid_centers"].shape == (2, 3, 3) and arrays["cylinder_radii"].shape == (2, 2)
    assert arrays["volume_centers"].shape == (2, 4, 3) and arrays["negative_volumes"].shape == (3, 4)
    np.testing.assert_array_equal(arrays["scene_row"], [0, 1, 1])
    # padding: identity quaternions, zero sizes, False masks; real rows kept
    np.testing.assert_array_equal(arrays["cuboid_quats"][1, 1:], [[1, 0, 0, 0]] * 2)
    np.testing.assert_array_equal(arrays["cuboid_quats"][0], [[0, 1, 0, 0]] * 3)
    np.testing.assert_array_equal(arrays["volume_quats"][0], [[1, 0, 0, 0]] * 4)
    assert not arrays["volume_dims"][0].any() and not arrays["negative_volumes"][0].any()
    np.testing.assert_array_equal(arrays["cylinder_quats"][0, 0], [0, 0, 1, 0])  # the scene's own padding row
    np.testing.assert_array_equal(arrays["negative_volumes"][1], [True, True, False, True])
    rows = [{"problem_id": p, "scene_id": 1000 + s, "scene_index": s, "pair_index": 0, "scene_type": "cubby",
             "problem_type": "task", "expert": "global", "direction": "forward", "split": "train",
             "accepted": True, "error_codes": [], "shard": "train-000000", "row": k, "scene_row": s, "seed": 0}
            for k, (p, s) in enumerate([(1, 0), (2, 1), (3, 1)])]
    shard = ShardData(shard_id="train-000000", split="train", arrays=arrays, index=rows_to_table(rows))
    assert shard.num_trajectories == 3 and shard.num_volumes == 4


def test_stack_of_nothing_has_one_padding_row_per_padded_axis():
    arrays = stack_records([], [], [])
    assert arrays["cuboid_centers"].shape == (0, 1, 3) and arrays["trajectories"].shape == (0, 50, 7)
    assert arrays["negative_volumes"].shape == (0, 1) and arrays["scene_id"].shape == (0,)


def test_stack_rejects_misaligned_scene_rows():
    with pytest.raises(ValueError, match=r"1 trajectories but 2 scene rows"):
        stack_records([_scene(0, 1, 1, 0)], [_trajectory(1, 0)], [0, 0])
    with pytest.raises(ValueError, match=r"scene rows must be in \[0, 1\)"):
        stack_records([_scene(0, 1, 1, 0)], [_trajectory(1, 0)], [1])
