"""Torch SDFs, the robot point set under fk_torch, and the policy losses."""

from __future__ import annotations

import numpy as np
import torch

from robot.kinematics import fk
from robot.primitives import Cuboid, Cylinder
from training.losses import (LossWeights, RobotPoints, cuboid_sdf_torch, cylinder_sdf_torch, normalize,
                             policy_losses, scene_sdf_torch, unnormalize)


def _quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def test_sdfs_match_robot_primitives():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3)) * 0.4
    box = Cuboid([0.1, 0.2, 0.3], [0.3, 0.2, 0.5], _quat(rng))
    cyl = Cylinder([0.1, -0.2, 0.1], 0.15, 0.4, _quat(rng))
    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float64))
    p = t(pts)[None]
    sb = cuboid_sdf_torch(p, t(box.center)[None, None], t(box.dims)[None, None], t(box.quat)[None, None])[0, 0]
    sc = cylinder_sdf_torch(p, t(cyl.center)[None, None], t([cyl.radius])[None], t([cyl.height])[None],
                            t(cyl.quat)[None, None])[0, 0]
    np.testing.assert_allclose(sb.numpy(), box.sdf(pts), atol=2e-6)
    np.testing.assert_allclose(sc.numpy(), cyl.sdf(pts), atol=2e-6)


def test_padding_rows_are_not_obstacles_and_gradients_are_finite():
    p = torch.zeros(1, 4, 3, requires_grad=True)  # at the origin, where padding rows sit
    batch = {
        "cuboid_centers": torch.zeros(1, 2, 3), "cuboid_dims": torch.tensor([[[0.2, 0.2, 0.2], [0, 0, 0]]]),
        "cuboid_quats": torch.tensor([[[1.0, 0, 0, 0], [1, 0, 0, 0]]]),
        "cylinder_centers": torch.zeros(1, 1, 3), "cylinder_radii": torch.zeros(1, 1),
        "cylinder_heights": torch.zeros(1, 1), "cylinder_quats": torch.tensor([[[1.0, 0, 0, 0]]]),
    }
    batch["cuboid_centers"][0, 0] = torch.tensor([1.0, 0, 0])
    sdf = scene_sdf_torch(p, batch)
    np.testing.assert_allclose(sdf.detach().numpy(), 0.9, atol=1e-5)  # only the real box counts
    inside = torch.tensor([[[1.0, 0.0, 0.05]]], requires_grad=True)
    d = scene_sdf_torch(inside, batch)
    d.sum().backward()
    assert d.item() < 0 and torch.all(torch.isfinite(inside.grad))


def test_robot_points_follow_numpy_fk():
    rp = RobotPoints.from_sampler(256)
    q = np.random.default_rng(2).uniform(-1, 1, (3, 7))
    got = rp(torch.tensor(q)).numpy()
    frames = fk(q)
    link = rp.link.numpy()
    local = rp.local.numpy().astype(np.float64)
    t = frames[:, link]  # (B, P, 4, 4)
    want = np.einsum("bpij,pj->bpi", t[..., :3, :3], local) + t[..., :3, 3]
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_policy_losses():
    rp = RobotPoints.from_sampler(128)
    rng = np.random.default_rng(3)
    sup = torch.tensor(rng.uniform(-0.5, 0.5, (4, 7)), dtype=torch.float32)
    empty = {
        "supervision": sup,
        "cuboid_centers": torch.zeros(4, 1, 3), "cuboid_dims": torch.zeros(4, 1, 3),
        "cuboid_quats": torch.tensor([1.0, 0, 0, 0]).expand(4, 1, 4),
        "cylinder_centers": torch.zeros(4, 1, 3), "cylinder_radii": torch.zeros(4, 1),
        "cylinder_heights": torch.zeros(4, 1), "cylinder_quats": torch.tensor([1.0, 0, 0, 0]).expand(4, 1, 4),
    }
    zero = policy_losses(sup.clone(), empty, rp)
    assert zero["point_match"].item() < 1e-10 and zero["collision"].item() == 0.0
    pred = (sup + 0.1).requires_grad_(True)
    out = policy_losses(pred, empty, rp, LossWeights(point_match=2.0, collision=5.0))
    out["loss"].backward()
    assert out["point_match"].item() > 0 and torch.isclose(out["loss"], 2 * out["point_match"])
    assert torch.all(torch.isfinite(pred.grad)) and pred.grad.abs().sum() > 0
    # a big box around the robot: every point penetrates, so the hinge is > margin
    boxed = dict(empty, cuboid_dims=torch.full((4, 1, 3), 4.0))
    hit = policy_losses(sup, boxed, rp)
    assert hit["collision"].item() > 0.03
    q = torch.tensor(rng.uniform(-1, 1, (5, 7)))
    np.testing.assert_allclose(unnormalize(normalize(q)).numpy(), q.numpy(), atol=1e-12)
    assert torch.all(normalize(unnormalize(torch.ones(2, 7))) == 1)
