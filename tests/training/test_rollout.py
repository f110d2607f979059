"""Rollouts and the paper's metrics on hand-made trajectories with known answers, and a replay of the
stored expert trajectories through the closed loop that must score what the experts scored."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Obstacles
from robot.transforms import make_pose, rot_z
from training.pointcloud import FaceTable, PointCloudSampler
from training.rollout import (
    ExpertReplay, RolloutConfig, SceneCheckers, evaluate_split, evaluate_trajectory, load_split_problems, rollout,
    summarize,
)
from training.stream import PRIMITIVE_KEYS, normalize_np

Q0 = np.array(NEUTRAL_CONFIG)
Q1 = Q0 + np.array([0.3, 0.2, -0.2, 0.3, 0.1, 0.2, 0.3])


def _line(a, b, n=50):
    s = np.linspace(0, 1, n)[:, None]
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a + (b - a) * blend


def _far_scene():
    return Obstacles.from_arrays([[2.0, 2.0, 2.0]], [[0.1, 0.1, 0.1]], [[1, 0, 0, 0]],
                                 np.zeros((0, 3)), [], [], np.zeros((0, 4)))


def test_metrics_on_hand_made_trajectories():
    traj = _line(Q0, Q1)
    goal = eef_pose(Q1)
    far = SceneCheckers(_far_scene())
    rows = {}
    rows["reach"] = evaluate_trajectory(traj, goal, far)
    shifted = goal.copy()
    shifted[0, 3] += 0.03
    rows["3cm"] = evaluate_trajectory(traj, shifted, far)
    turned = make_pose(goal[:3, :3] @ rot_z(np.radians(20.0))[:3, :3], goal[:3, 3])
    rows["20deg"] = evaluate_trajectory(traj, turned, far)
    beyond = traj.copy()
    beyond[25, 0] = 2.95  # joint 1 limit is 2.8973
    rows["limit"] = evaluate_trajectory(beyond, goal, far)
    mid = eef_pose(traj[25])[:3, 3]
    box = Obstacles.from_arrays([mid], [[0.2, 0.2, 0.2]], [[1, 0, 0, 0]], np.zeros((0, 3)), [], [], np.zeros((0, 4)))
    rows["collide"] = evaluate_trajectory(traj, goal, SceneCheckers(box))

    r = rows["reach"]
    assert all(row["success"] == (not row["error_codes"]) for row in rows.values())  # success = verify's gate
    assert rows["limit"]["error_codes"][0] == "joint_limit" and "env_collision" in rows["collide"]["error_codes"]
    assert r["success"] and r["position_error_m"] < 1e-6 and r["rotation_error_deg"] < 1e-3
    assert not (r["env_collision"] or r["self_collision"] or r["joint_limit"]) and r["steps"] == 49
    assert rows["3cm"]["position_error_m"] == pytest.approx(0.03, abs=1e-6) and not rows["3cm"]["success"]
    assert rows["20deg"]["rotation_error_deg"] == pytest.approx(20.0, abs=1e-4) and not rows["20deg"]["success"]
    assert rows["limit"]["joint_limit"] and not rows["limit"]["success"]
    assert rows["collide"]["env_collision"] and not rows["collide"]["success"]

    s = summarize(list(rows.values()), time_per_step_s=0.5)
    assert s["problems"] == 5
    assert s["success_pct"] == 20.0 and s["env_collision_pct"] == 20.0 and s["joint_limit_pct"] == 20.0
    assert s["self_collision_pct"] == 0.0
    assert s["within_1cm_pct"] == 80.0 and s["within_5cm_pct"] == 100.0
    assert s["within_15deg_pct"] == 80.0 and s["within_30deg_pct"] == 100.0
    assert s["time_per_step_s"] == 0.5 and s["mean_steps"] == 49.0
    assert s["position_error_cm_median"] == pytest.approx(0.0, abs=1e-4)  # 4 of 5 reach the position
    assert s["orientation_error_deg_median"] == pytest.approx(0.0, abs=1e-3)


class _TowardGoal(torch.nn.Module):
    """A stand-in policy with a known closed loop: move 20 % of the way to a goal configuration."""

    def __init__(self, goal: np.ndarray, gain: float):
        super().__init__()
        self.register_buffer("goal", torch.tensor(normalize_np(goal), dtype=torch.float32))
        self.gain = gain
        self.calls = 0

    def forward(self, point_cloud, configuration):
        assert point_cloud.shape[1:] == (6272, 4)
        self.calls += 1
        return self.gain * (self.goal - configuration)


def test_rollout_stops_at_the_target_and_after_the_step_limit():
    obstacles = _far_scene()
    arrays = obstacles.arrays()
    faces = FaceTable.from_arrays(*(np.asarray(arrays[k])[None] for k in PRIMITIVE_KEYS))
    goal = eef_pose(Q1)[None].repeat(3, 0)
    start = np.stack([Q0, Q0, Q1])
    paths, dt = rollout(_TowardGoal(Q1, 0.2), start, goal, faces, np.zeros(3, dtype=np.int64))
    assert len(paths[2]) == 1  # already at the target: no step
    at_once = evaluate_trajectory(paths[2], goal[2], SceneCheckers(obstacles))  # a one-configuration trajectory
    assert at_once["success"] and at_once["steps"] == 0 and at_once["ee_path_length_m"] == 0.0
    assert 2 < len(paths[0]) < 60 and np.array_equal(paths[0], paths[1])
    ok = evaluate_trajectory(paths[0], goal[0], SceneCheckers(obstacles))
    assert ok["position_error_m"] < 0.01 and ok["rotation_error_deg"] < 15
    assert dt > 0
    still, _ = rollout(_TowardGoal(Q1, 0.0), start[:1], goal[:1], faces, np.zeros(1, dtype=np.int64),
                       config=RolloutConfig(max_steps=7))
    assert len(still[0]) == 8 and np.allclose(still[0], Q0)


def test_evaluate_split_scores_expert_trajectories(tiny_dataset):
    rows, summary = evaluate_split(tiny_dataset, "train", limit=5)
    assert summary["problems"] == 5 and len(rows) == 5
    # synthetic targets are the FK of each trajectory's last configuration
    assert summary["within_1cm_pct"] == 100.0 and summary["within_15deg_pct"] == 100.0
    assert summary["joint_limit_pct"] == 0.0


def _volume_dataset(path):
    """One scene (a far-away box), four copies of the expert trajectory Q0 -> Q1 that reach their
    target exactly; only the stored volumes differ: (goal volume, negative volumes) =
    (around the hand, -), (elsewhere, -), (around, a negative around the hand too), (none, -)."""
    from robot.primitives import Cuboid
    from robot.transforms import matrix_to_pose7
    from schemas.ids import problem_id, scene_id
    from schemas.index import rows_to_table
    from schemas.shard import ShardData
    from schemas.writer import DatasetWriter

    traj = _line(Q0, Q1).astype(np.float32)
    hand = eef_pose(Q1)[:3, 3]
    boxes = [Cuboid(hand, [0.1] * 3), Cuboid(hand + [0.0, 0.3, 0.0], [0.1] * 3), Cuboid(hand, [0.3] * 3)]
    goal = np.array([0, 1, 0, -1], np.int32)
    neg = np.zeros((4, 3), bool)
    neg[0, 1] = neg[1, 0] = neg[2, 2] = True
    n = len(goal)
    rows = [{"problem_id": problem_id(1, 0, i, "forward", "global"), "scene_id": scene_id(1, 0), "scene_index": 0,
             "pair_index": i, "scene_type": "cubby", "problem_type": "task", "expert": "global",
             "direction": "forward", "split": "test", "accepted": True, "error_codes": [], "shard": "test-000000",
             "row": i, "scene_row": 0, "seed": 1} for i in range(n)]
    arrays = {
        "trajectories": np.repeat(traj[None], n, 0), "problem_id": np.array([r["problem_id"] for r in rows]),
        "scene_row": np.zeros(n, np.int32),
        "target_pose": np.repeat(matrix_to_pose7(eef_pose(traj[-1].astype(np.float64)))[None], n, 0),
        "scene_id": np.array([scene_id(1, 0)]), "scene_index": np.array([0]),
        "num_cuboids": np.array([1], np.int32), "num_cylinders": np.array([0], np.int32),
        "cuboid_centers": [[[2.0, 2.0, 2.0]]], "cuboid_dims": [[[0.1] * 3]], "cuboid_quats": [[[1, 0, 0, 0]]],
        "cylinder_centers": np.zeros((1, 1, 3)), "cylinder_radii": np.zeros((1, 1)),
        "cylinder_heights": np.zeros((1, 1)), "cylinder_quats": [[[1, 0, 0, 0]]],
        "goal_volume": goal, "negative_volumes": neg, "num_volumes": np.array([3], np.int32),
        "volume_centers": [[b.center for b in boxes]], "volume_dims": [[b.dims for b in boxes]],
        "volume_quats": [[b.quat for b in boxes]],
    }
    w = DatasetWriter(path, {"seed": 1})
    w.write_shard(ShardData("test-000000", "test", arrays, rows_to_table(rows)))
    w.write_index()
    return rows


def test_evaluate_split_applies_the_stored_volumes(tmp_path):
    rows = _volume_dataset(tmp_path / "ds")
    got, summary = evaluate_split(str(tmp_path / "ds"), "test")
    by_id = {r["problem_id"]: r for r in got}
    res = [by_id[r["problem_id"]] for r in rows]
    assert [r["right_volume"] for r in res] == [True, False, False, True]
    assert [r["success"] for r in res] == [True, False, False, True]
    assert all(r["position_error_m"] < 1e-5 and not r["env_collision"] for r in res)
    assert summary["success_pct"] == 50.0 and summary["wrong_volume_pct"] == 50.0


def test_evaluate_split_on_a_dataset_without_volumes():
    """A v1 dataset written before the volume arrays: evaluated with no volumes (right_volume True)."""
    from pathlib import Path

    old = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1_pre_volumes"
    got, summary = evaluate_split(str(old), "train", limit=2)
    assert len(got) == 2 and all(r["right_volume"] for r in got) and summary["wrong_volume_pct"] == 0.0


def _replay_matches_the_stored_scores(path: str, split: str) -> tuple[list[dict], list[dict]]:
    problems = load_split_problems(path, split)
    stored, _ = evaluate_split(path, split, problems=problems)
    traj = np.concatenate([p.trajectories for p in problems])
    targets = np.concatenate([p.targets for p in problems])
    replay = ExpertReplay(traj, targets)
    config = RolloutConfig(max_steps=traj.shape[1] - 1, stop_at_target=False)
    replayed, summary = evaluate_split(path, split, replay, problems=problems, config=config, batch_size=7)
    assert [r["problem_id"] for r in replayed] == [r["problem_id"] for r in stored]
    assert [r["error_codes"] for r in replayed] == [r["error_codes"] for r in stored]
    assert [r["success"] for r in replayed] == [r["success"] for r in stored]
    for a, b in zip(stored, replayed):
        assert b["steps"] == a["steps"]
        assert b["position_error_m"] == pytest.approx(a["position_error_m"], abs=1e-5)
        assert b["rotation_error_deg"] == pytest.approx(a["rotation_error_deg"], abs=1e-3)
    assert summary["time_per_step_s"] > 0
    return stored, replayed


def test_expert_replay_through_the_closed_loop_scores_the_stored_trajectories(tiny_dataset):
    """The stored trajectories replayed as a "policy" by the batched rollout get exactly the error
    codes (and success) that the same verifier gives the stored trajectories; the synthetic
    trajectories pass through random obstacles, so both outcomes occur."""
    stored, _ = _replay_matches_the_stored_scores(tiny_dataset, "train")
    assert {r["success"] for r in stored} == {True, False}
