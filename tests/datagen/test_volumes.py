"""Support volumes in datagen: encoding a real scene's goals, assembling them into a shard, and
`mpigen validate` re-checking `wrong_volume` from the stored volumes (no Ray, no planning)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datagen.validate import format_report, validate_dataset
from schemas.volumes import encode_goal_volumes
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Cuboid
from robot.transforms import matrix_to_pose7
from schemas.ids import problem_id, scene_id
from schemas.index import rows_to_table
from schemas.shard import ShardData
from schemas.writer import DatasetWriter

PRE_VOLUMES = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1_pre_volumes"
Q0 = np.array(NEUTRAL_CONFIG)
Q1 = Q0 + np.array([0.3, 0.2, -0.2, 0.3, 0.1, 0.2, 0.3])


def _line(a, b, n=50):
    s = np.linspace(0, 1, n)[:, None]
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def test_encode_goal_volumes_of_a_real_cubby_scene():
    from datagen.config import demo_config
    from datagen.solver import GOAL_PREFIX, SolverState
    from schemas.records import SceneRecord

    state = SolverState(demo_config().to_dict())
    head, arrays = state.build_scene(1)  # demo scene 1: a cubby task scene
    assert head["ok"] and head["scene_type"] == "cubby"
    scene = SceneRecord.from_arrays(arrays)
    pair = state.pairs[0]
    n = int(scene.num_volumes)
    assert n == len(scene.volume_centers) >= 2
    for k, d in enumerate(("forward", "backward")):
        goal = pair.problem(d).goal
        g = int(arrays[GOAL_PREFIX + "goal_volume"][0, k])
        assert g >= 0
        np.testing.assert_allclose(scene.volume_centers[g], goal.volume.center, atol=1e-6)  # float32 record
        negs = np.flatnonzero(arrays[GOAL_PREFIX + "negative_volumes"][0, k])
        assert len(negs) == len(goal.negative_volumes) == n - 1 and g not in negs
        # the target position lies in its own volume and in none of the others
        from experts.verify import points_in_cuboid

        p = goal.pose[:3, 3]
        assert points_in_cuboid(p, goal.volume)[0]
        assert not any(points_in_cuboid(p, v)[0] for v in goal.negative_volumes)


def test_encode_appends_foreign_volumes_and_rejects_self_negative():
    a, b, c = (Cuboid([i, 0, 0], [0.1, 0.1, 0.1]) for i in range(3))

    class Goal:
        def __init__(self, volume, negative_volumes=()):
            self.volume, self.negative_volumes = volume, negative_volumes

    enc = encode_goal_volumes([a, b], [Goal(b, (a,)), Goal(None), Goal(Cuboid([0, 0, 0], [0.1] * 3), (c,))])
    assert enc["goal_volume"].tolist() == [1, -1, 0]
    assert enc["volume_centers"][:, 0].tolist() == [0, 1, 2]  # c appended
    assert enc["negative_volumes"].tolist() == [[True, False, False], [False] * 3, [False, False, True]]
    empty = encode_goal_volumes([], [Goal(None)])
    assert empty["volume_centers"].shape == (0, 3) and empty["negative_volumes"].shape == (1, 0)
    with pytest.raises(ValueError, match="also one of its negative"):
        encode_goal_volumes([a], [Goal(a, (a,))])


def _volume_shard(goal_volume, negative_volumes, volumes) -> ShardData:
    """One scene (a far-away box), three identical accepted trajectories Q0 -> Q1 reaching their
    target exactly; only their stored volumes differ."""
    traj = _line(Q0, Q1).astype(np.float32)
    n = len(goal_volume)
    target = matrix_to_pose7(eef_pose(traj[-1].astype(np.float64))).astype(np.float32)
    rows = []
    for i in range(n):
        rows.append({"problem_id": problem_id(0, 0, i, "forward", "global"), "scene_id": scene_id(0, 0),
                     "scene_index": 0, "pair_index": i, "scene_type": "cubby", "problem_type": "task",
                     "expert": "global", "direction": "forward", "split": "train", "accepted": True,
                     "error_codes": [], "shard": "train-000000", "row": i, "scene_row": 0, "seed": 0})
    v = len(volumes)
    arrays = {
        "trajectories": np.repeat(traj[None], n, 0), "problem_id": np.array([r["problem_id"] for r in rows]),
        "scene_row": np.zeros(n, np.int32), "target_pose": np.repeat(target[None], n, 0),
        "scene_id": np.array([scene_id(0, 0)]), "scene_index": np.array([0]),
        "num_cuboids": np.array([1], np.int32), "num_cylinders": np.array([0], np.int32),
        "cuboid_centers": [[[2.0, 2.0, 2.0]]], "cuboid_dims": [[[0.1, 0.1, 0.1]]], "cuboid_quats": [[[1, 0, 0, 0]]],
        "cylinder_centers": np.zeros((1, 1, 3)), "cylinder_radii": np.zeros((1, 1)),
        "cylinder_heights": np.zeros((1, 1)), "cylinder_quats": [[[1, 0, 0, 0]]],
        "goal_volume": np.array(goal_volume, np.int32), "negative_volumes": np.array(negative_volumes, bool),
        "num_volumes": np.array([v], np.int32),
        "volume_centers": np.array([[b.center for b in volumes]]), "volume_dims": np.array([[b.dims for b in volumes]]),
        "volume_quats": np.array([[b.quat for b in volumes]]),
    }
    return ShardData("train-000000", "train", arrays, rows_to_table(rows))


def test_validate_rechecks_wrong_volume_from_stored_volumes(tmp_path):
    hand = eef_pose(Q1)[:3, 3]
    around = Cuboid(hand, [0.1, 0.1, 0.1])              # holds the final hand
    elsewhere = Cuboid(hand + [0.3, 0.0, 0.0], [0.1, 0.1, 0.1])
    # row 0: in its volume, outside its negative -> fine; row 1: goal volume elsewhere -> wrong;
    # row 2: in its volume but also inside a negative volume -> wrong
    data = _volume_shard([0, 1, 0], [[False, True, False], [True, False, False], [False, False, True]],
                         [around, elsewhere, Cuboid(hand, [0.2, 0.2, 0.2])])
    w = DatasetWriter(tmp_path / "ds", {"seed": 0})
    w.write_shard(data)
    w.write_index()
    report = validate_dataset(str(tmp_path / "ds"), sample=3)
    text = format_report(report)
    assert report.reverified == 3 and not report.ok, text
    bad = sorted(f.where for f in report.findings)
    assert bad == ["shards/train-000000.zarr row 1", "shards/train-000000.zarr row 2"], text
    assert all("wrong_volume" in f.message and "env_collision" not in f.message for f in report.findings)
    assert not any("no support volumes" in n for n in report.notes)


def test_validate_old_dataset_without_volumes():
    """The pre-volume golden dataset validates structurally; re-verification says wrong_volume was
    not re-checked (its random-walk trajectories do fail the other checks)."""
    report = validate_dataset(str(PRE_VOLUMES), sample=0)
    assert report.ok, format_report(report)
    report = validate_dataset(str(PRE_VOLUMES), sample=1)
    assert report.reverified == 1
    assert any("stores no support volumes" in n for n in report.notes)
    assert not any("wrong_volume" in f.message for f in report.findings)
