"""TrajectoryStream: layout, geometry of the points, freshness, reproducibility, exactly-once
coverage over ranks × DataLoader workers, and resume across world shapes."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import fk
from robot.primitives import Cuboid, Cylinder
from robot.transforms import invert, pose7_to_matrix
from schemas.reader import open_dataset
from training import TrajectoryStream
from training.stream import PRIMITIVE_KEYS, unnormalize_np


def _items(stream, limit=None):
    out = []
    for item in stream:
        out.append(item)
        if limit is not None and len(out) >= limit:
            break
    return out


def _key(item):
    return int(item["problem_id"]), int(item["timestep"])


def test_item_layout(tiny_dataset):
    stream = TrajectoryStream(tiny_dataset, batch_size=8, seed=1)
    assert stream.num_samples == 900 and len(stream) == 900
    items = _items(stream, 40)
    it = items[0]
    assert it["point_cloud"].shape == (6272, 4) and it["point_cloud"].dtype == torch.float32
    labels = it["point_cloud"][:, 3]
    assert (labels == 0).sum() == 2048 and (labels == 1).sum() == 4096 and (labels == 2).sum() == 128
    assert torch.all(labels[:2048] == 0) and torch.all(labels[2048:6144] == 1) and torch.all(labels[6144:] == 2)
    for k in ("configuration", "supervision", "target_pose"):
        assert it[k].shape == (7,) and it[k].dtype == torch.float32
    for item in items:
        assert torch.all(item["configuration"].abs() <= 1.0)
    assert it["problem_id"].dtype == torch.int64 and it["timestep"].dtype == torch.int64
    c, y = stream.num_cuboids, stream.num_cylinders
    shapes = {"cuboid_centers": (c, 3), "cuboid_dims": (c, 3), "cuboid_quats": (c, 4),
              "cylinder_centers": (y, 3), "cylinder_radii": (y,), "cylinder_heights": (y,),
              "cylinder_quats": (y, 4)}
    for k in PRIMITIVE_KEYS:
        assert tuple(it[k].shape) == shapes[k]
    batch = next(iter(torch.utils.data.DataLoader(stream, batch_size=8)))
    assert batch["point_cloud"].shape == (8, 6272, 4)


def _lookup(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    table = {}
    for e in ds.shards("train"):
        sh = ds.open_shard(e)
        traj, pid, srow = sh.read("trajectories"), sh.read("problem_id"), sh.read("scene_row")
        tp = sh.read("target_pose")
        prims = {k: sh.read(k) for k in PRIMITIVE_KEYS}
        for i in range(len(pid)):
            table[int(pid[i])] = (traj[i], tp[i], {k: v[srow[i]] for k, v in prims.items()})
    return table


def test_supervision_and_noise_follow_the_trajectory(tiny_dataset):
    table = _lookup(tiny_dataset)
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    items = _items(TrajectoryStream(tiny_dataset, batch_size=16, seed=2), 200)
    noise = []
    for it in items:
        traj, _, _ = table[int(it["problem_id"])]
        t = int(it["timestep"])
        sup = unnormalize_np(it["supervision"].numpy())
        np.testing.assert_allclose(sup, traj[min(t + 1, 49)], atol=2e-5)
        q = unnormalize_np(it["configuration"].numpy())
        assert np.all(q >= lo - 1e-5) and np.all(q <= hi + 1e-5)
        noise.append(q - traj[t])
    noise = np.concatenate(noise)
    assert 0.010 < noise.std() < 0.020  # σ = 0.015 rad (clamping trims a little)
    quiet = _items(TrajectoryStream(tiny_dataset, batch_size=16, seed=2, noise_std=0.0), 20)
    for it in quiet:
        traj, _, _ = table[int(it["problem_id"])]
        np.testing.assert_allclose(unnormalize_np(it["configuration"].numpy()), traj[int(it["timestep"])], atol=2e-5)


@pytest.mark.parametrize("target_points", ["final", "target"])
def test_points_lie_on_robot_obstacles_and_gripper(tiny_dataset, target_points):
    stream = TrajectoryStream(tiny_dataset, batch_size=4, seed=3, target_points=target_points)
    table = _lookup(tiny_dataset)
    sampler = stream.sampler
    trees = {k: cKDTree(pool) for k, pool, _ in sampler._links}
    grip_tree = cKDTree(sampler._target)
    for it in _items(stream, 6):
        pc = it["point_cloud"].numpy().astype(np.float64)
        q = unnormalize_np(it["configuration"].numpy())
        frames = fk(q)
        # robot: every point maps back onto its link's surface pool at the (noisy) config
        start = 0
        for k, _, m in sampler._links:
            pts = pc[start : start + m, :3]
            local = (pts - frames[k, :3, 3]) @ frames[k, :3, :3]
            assert trees[k].query(local)[0].max() < 1e-5
            start += m
        # obstacles: on the surface of one of the scene's primitives
        _, tp, prims = table[int(it["problem_id"])]
        obs = pc[2048:6144, :3]
        dist = [np.abs(Cuboid(prims["cuboid_centers"][j], prims["cuboid_dims"][j], prims["cuboid_quats"][j]).sdf(obs))
                for j in range(len(prims["cuboid_dims"])) if np.all(prims["cuboid_dims"][j] > 0)]
        dist += [np.abs(Cylinder(prims["cylinder_centers"][j], prims["cylinder_radii"][j], prims["cylinder_heights"][j],
                                 prims["cylinder_quats"][j]).sdf(obs))
                 for j in range(len(prims["cylinder_radii"])) if prims["cylinder_radii"][j] > 0 and prims["cylinder_heights"][j] > 0]
        assert np.min(dist, axis=0).max() < 1e-5
        # target: the gripper pool at FK of the final configuration (default), or at the stored target
        traj = table[int(it["problem_id"])][0]
        pose = fk(traj[-1:].astype(np.float64))[0, -1] if target_points == "final" else pose7_to_matrix(tp.astype(np.float64))
        t_inv = invert(pose)
        local = pc[6144:, :3] @ t_inv[:3, :3].T + t_inv[:3, 3]
        assert grip_tree.query(local)[0].max() < 1e-5


def test_obstacle_points_are_area_weighted():
    from training.pointcloud import FaceTable

    # one 1×1×0.01 slab and one 0.1 cube: areas 2.04 and 0.06
    ft = FaceTable.from_arrays(
        np.array([[[0, 0, 0], [2, 0, 0]]]), np.array([[[1, 1, 0.01], [0.1, 0.1, 0.1]]]),
        np.array([[[1, 0, 0, 0], [1, 0, 0, 0]]]), np.zeros((1, 1, 3)), np.zeros((1, 1)), np.zeros((1, 1)),
        np.array([[[1, 0, 0, 0]]]))
    pts = ft.sample(np.zeros(50, dtype=np.int64), 4096, np.random.default_rng(0)).reshape(-1, 3)
    share = np.mean(pts[:, 0] > 1.5)
    assert abs(share - 0.06 / 2.1) < 0.003
    # the reference's allocation: int(area share × 4096) + 500 per primitive, 4096 from the union
    pts = ft.sample(np.zeros(50, dtype=np.int64), 4096, np.random.default_rng(0), allocation="reference")
    small, large = np.floor(0.06 / 2.1 * 4096) + 500, np.floor(2.04 / 2.1 * 4096) + 500
    share = np.mean(pts.reshape(-1, 3)[:, 0] > 1.5)
    assert abs(share - small / (small + large)) < 0.005
    per_sample = (pts[..., 0] > 1.5).sum(axis=1)
    assert per_sample.min() > 350  # ≈ 423 expected, against ≈ 117 area-weighted
    with pytest.raises(ValueError, match="reference, area"):
        ft.sample(np.zeros(1, dtype=np.int64), 16, np.random.default_rng(0), allocation="volume")


def test_stream_options_are_validated(tiny_dataset):
    with pytest.raises(ValueError, match="final, target"):
        TrajectoryStream(tiny_dataset, target_points="goal")
    with pytest.raises(ValueError, match="reference, area"):
        TrajectoryStream(tiny_dataset, obstacle_allocation="uniform")
    assert TrajectoryStream(tiny_dataset, obstacle_allocation="area").sampler.obstacle_allocation == "area"


def test_fresh_points_same_supervision_and_reproducible(tiny_dataset):
    def epoch(seed, k):
        s = TrajectoryStream(tiny_dataset, batch_size=8, seed=seed)
        s.set_epoch(k)
        return {_key(it): it for it in _items(s)}

    e0, e0b, e1 = epoch(7, 0), epoch(7, 0), epoch(7, 1)
    assert e0.keys() == e1.keys() and len(e0) == 900
    for key in list(e0)[:50]:
        for k in ("point_cloud", "configuration", "supervision"):
            assert torch.equal(e0[key][k], e0b[key][k])  # a fixed seed reproduces the epoch
        assert torch.equal(e0[key]["configuration"], e1[key]["configuration"])
        assert torch.equal(e0[key]["supervision"], e1[key]["supervision"])
        assert not torch.equal(e0[key]["point_cloud"], e1[key]["point_cloud"])  # fresh points
    order0 = [_key(it) for it in _items(TrajectoryStream(tiny_dataset, batch_size=8, seed=7))]
    s = TrajectoryStream(tiny_dataset, batch_size=8, seed=7)
    s.set_epoch(1)
    assert order0 != [_key(it) for it in _items(s)]  # the shuffle follows the epoch


def test_exactly_once_over_two_ranks_and_two_workers(tiny_dataset):
    seen = []
    for rank in range(2):
        stream = TrajectoryStream(tiny_dataset, batch_size=8, seed=11, rank=rank, world_size=2)
        loader = torch.utils.data.DataLoader(stream, batch_size=8, num_workers=2)
        n = 0
        for batch in loader:
            seen.extend(zip(batch["problem_id"].tolist(), batch["timestep"].tolist()))
            n += len(batch["problem_id"])
        assert n == len(stream)
    assert len(seen) == 900 and len(set(seen)) == 900


@pytest.mark.parametrize("before,after", [((2, 8), (3, 5)), ((3, 4), (1, 16)), ((1, 7), (2, 7))])
def test_resume_mid_epoch_across_world_shapes(tiny_dataset, before, after):
    ranks, batch = before
    consumed = []
    states = []
    for r in range(ranks):
        s = TrajectoryStream(tiny_dataset, batch_size=batch, seed=5, rank=r, world_size=ranks)
        s.set_epoch(2)
        loader = iter(torch.utils.data.DataLoader(s, batch_size=batch, num_workers=0))
        for _ in range(4):  # every rank consumes 4 batches
            b = next(loader)
            consumed.extend(zip(b["problem_id"].tolist(), b["timestep"].tolist()))
        states.append(s.state_dict(samples_seen=4 * batch))
    assert all(st == states[0] for st in states)
    assert states[0]["epoch"] == 2 and states[0]["offset"] == 4 * batch * ranks
    ranks2, batch2 = after
    rest = []
    for r in range(ranks2):
        s = TrajectoryStream(tiny_dataset, batch_size=batch2, seed=0, rank=r, world_size=ranks2)
        s.load_state_dict(states[0])
        s.set_epoch(2)  # same epoch: keeps the offset
        rest.extend(_key(it) for it in _items(s))
    everything = consumed + rest
    assert len(everything) == 900 and len(set(everything)) == 900


def test_state_at_epoch_end_moves_to_next_epoch(tiny_dataset):
    s = TrajectoryStream(tiny_dataset, batch_size=100, seed=1)
    _items(s)
    assert s.state_dict() == {"epoch": 1, "offset": 0, "seed": 1, "num_samples": 900}


def test_bad_arguments(tiny_dataset):
    with pytest.raises(ValueError, match="split"):
        TrajectoryStream(tiny_dataset, "training")
    with pytest.raises(ValueError, match="rank"):
        TrajectoryStream(tiny_dataset, rank=0)
    with pytest.raises(FileNotFoundError):
        TrajectoryStream(tiny_dataset + "-missing")


def test_compiled_and_numpy_paths_agree(tiny_dataset):
    from training.pointcloud import PointCloudSampler

    stream = TrajectoryStream(tiny_dataset, batch_size=8)
    data = stream._shard(0)
    n = len(data.trajectories)
    q = data.trajectories[:, 10].astype(np.float64)
    args = (q, data.target_frames, data.faces, data.scene_row)
    a = PointCloudSampler(fast=False).sample(*args, np.random.default_rng(4))
    b = PointCloudSampler(fast=True).sample(*args, np.random.default_rng(4))
    assert a.shape == (n, 6272, 4)
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)


def test_batched_mode_gives_the_same_blocks(tiny_dataset):
    items = TrajectoryStream(tiny_dataset, batch_size=16, seed=9)
    item_batches = [sorted(zip(b["problem_id"].tolist(), b["timestep"].tolist()))
                    for b in torch.utils.data.DataLoader(items, batch_size=16)]
    seen = []
    for rank in range(2):
        s = TrajectoryStream(tiny_dataset, batch_size=16, seed=9, batched=True, rank=rank, world_size=2)
        for b in torch.utils.data.DataLoader(s, batch_size=None, num_workers=2):
            assert b["point_cloud"].shape[1:] == (6272, 4) and b["point_cloud"].shape[0] <= 16
            seen.extend(zip(b["problem_id"].tolist(), b["timestep"].tolist()))
    assert len(seen) == 900 and len(set(seen)) == 900
    one = TrajectoryStream(tiny_dataset, batch_size=16, seed=9, batched=True)
    assert [sorted(zip(b["problem_id"].tolist(), b["timestep"].tolist())) for b in one] == item_batches


def test_batches_from_workers_equal_in_process_batches(tiny_dataset):
    """Worker batches (written into reused shared-memory slots, copied out on arrival) carry the same
    values, dtypes and shapes as in-process ones even when every batch is kept (slot reuse never
    changes a delivered batch), and their tensors do not overlap."""
    kw = dict(batch_size=16, seed=4, batched=True, num_robot_points=64, num_obstacle_points=64, num_target_points=8)
    here = list(TrajectoryStream(tiny_dataset, **kw))
    there = list(torch.utils.data.DataLoader(TrajectoryStream(tiny_dataset, **kw), batch_size=None, num_workers=1))
    assert len(here) == len(there) == 57
    for a, b in zip(here, there):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and b[k].is_contiguous()
            assert torch.equal(a[k], b[k]), k
    assert sum(type(b).__name__ == "_Batch" for b in there) > len(there) // 2  # the slot path is used
    assert {k: v.data_ptr() for k, v in copy.copy(there[0]).items()} == {k: v.data_ptr() for k, v in there[0].items()}
    b = there[0]
    before = {k: v.clone() for k, v in b.items()}
    b["point_cloud"].fill_(7.0)
    assert all(torch.equal(b[k], before[k]) for k in b if k != "point_cloud")
