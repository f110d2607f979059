"""Robot surface points: on the visual meshes, allocated by area, FK-consistent, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from robot.constants import JOINT_LIMITS, NEUTRAL_CONFIG
from robot.kinematics import EEF_INDEX, LINK_NAMES, fk, fk_torch
from robot.surface import RobotPointSampler, _visual_meshes


@pytest.fixture(scope="module")
def sampler():
    return RobotPointSampler()


def test_points_lie_on_the_visual_meshes(sampler):
    pts, link = sampler.link_points()
    assert pts.shape == (4096, 3) and link.shape == (4096,)
    for li, tri in _visual_meshes():
        mesh = trimesh.Trimesh(vertices=tri.reshape(-1, 3), faces=np.arange(len(tri) * 3).reshape(-1, 3), process=False)
        mine = pts[link == li]
        _, dist, _ = trimesh.proximity.closest_point(mesh, mine[:50])
        assert dist.max() < 1e-9, LINK_NAMES[li]


def test_allocated_by_area(sampler):
    _, link = sampler.link_points()
    areas = {}
    for li, tri in _visual_meshes():
        areas[li] = areas.get(li, 0) + 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    total = sum(areas.values())
    for li, a in areas.items():
        expected = 4096 * a / total
        assert abs(np.sum(link == li) - expected) < 4 * np.sqrt(expected) + 2, LINK_NAMES[li]


def test_robot_points_follow_fk_and_rng(sampler):
    rng = np.random.default_rng(0)
    q = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (3, 7))
    a = sampler.robot_points(q, 2048, np.random.default_rng(1))
    b = sampler.robot_points(q, 2048, np.random.default_rng(1))
    c = sampler.robot_points(q, 2048, np.random.default_rng(2))
    assert a.shape == (3, 2048, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # every returned point is one of the cache's points at that configuration, no repeats
    full = sampler.all_points(q)
    for i in range(3):
        d = np.linalg.norm(a[i][:, None] - full[i][None], axis=2).min(axis=1)
        assert d.max() < 1e-12
        assert len(np.unique(a[i].round(12), axis=0)) == 2048
    # differentiable torch transform of link_points gives the same cloud
    pts, link = sampler.link_points()
    frames = fk_torch(torch.as_tensor(q))
    t = frames[:, torch.as_tensor(link)]
    world = (t[..., :3, :3] @ torch.as_tensor(pts)[..., None])[..., 0] + t[..., :3, 3]
    np.testing.assert_allclose(world.numpy(), full, atol=1e-10)
    assert sampler.robot_points(NEUTRAL_CONFIG, 16, rng).shape == (16, 3)


def test_gripper_points_at_eef_pose_match_the_arm_cloud(sampler):
    q = NEUTRAL_CONFIG
    pose = fk(q)[EEF_INDEX]
    g = sampler.gripper_points(pose, 128, np.random.default_rng(0))
    assert g.shape == (128, 3)
    meshes = [trimesh.Trimesh(vertices=(tri.reshape(-1, 3) @ fk(q)[li][:3, :3].T + fk(q)[li][:3, 3]),
                              faces=np.arange(len(tri) * 3).reshape(-1, 3), process=False)
              for li, tri in _visual_meshes() if LINK_NAMES[li] in ("panda_hand", "panda_leftfinger", "panda_rightfinger")]
    dist = np.min([trimesh.proximity.closest_point(m, g)[1] for m in meshes], axis=0)
    assert dist.max() < 1e-9
    batch = sampler.gripper_points(np.stack([pose, pose]), 64, np.random.default_rng(0))
    assert batch.shape == (2, 64, 3)


def test_bad_input(sampler):
    with pytest.raises(ValueError, match="n must be in"):
        sampler.robot_points(NEUTRAL_CONFIG, 5000, np.random.default_rng(0))
    with pytest.raises(ValueError, match="shape"):
        sampler.robot_points(np.zeros(6), 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="poses"):
        sampler.gripper_points(np.eye(3), 10, np.random.default_rng(0))
