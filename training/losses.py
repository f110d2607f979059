"""Training losses of the MπNets policy, in torch (differentiable, batched, CPU or GPU).

* Point matching: robot surface points at the predicted and at the supervised configuration
  (the same fixed set of link-local points, moved by :func:`robot.kinematics.fk_torch`), compared
  with MSE + L1 (means over batch, points and coordinates).
* Collision: a hinge ``mean(max(0, margin − sdf))`` on the signed distance of the robot points at the
  predicted configuration to the scene's cuboids and cylinders (margin 3 cm). Padding rows (zero
  size) are ignored; the reference let a zero-size box at the origin act as an obstacle at the base.

Shapes: points (B, P, 3) [m]; cuboid_centers (B, C, 3), cuboid_dims (B, C, 3) full side lengths,
cuboid_quats (B, C, 4) (w, x, y, z); cylinder_centers (B, Y, 3), cylinder_radii (B, Y),
cylinder_heights (B, Y), cylinder_quats (B, Y, 4). Everything in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import fk_torch

__all__ = [
    "LossWeights",
    "quat_to_matrix_torch",
    "cuboid_sdf_torch",
    "cylinder_sdf_torch",
    "scene_sdf_torch",
    "RobotPoints",
    "normalize",
    "unnormalize",
    "policy_losses",
]

_FAR = 1e6  # signed distance given to padding rows [m]


@dataclass(frozen=True)
class LossWeights:
    """Weights of the two loss terms and the collision margin (reference: 1, 5, 0.03 m)."""

    point_match: float = 1.0
    collision: float = 5.0
    margin: float = 0.03

    def __post_init__(self):
        if self.point_match < 0 or self.collision < 0 or self.margin < 0:
            raise ValueError(f"loss weights and margin must be >= 0, got {self}")


def normalize(q: torch.Tensor) -> torch.Tensor:
    """Joint positions [rad] (..., 7) -> [-1, 1] over the real joint limits."""
    lim = torch.tensor(np.array(REAL_JOINT_LIMITS), dtype=q.dtype, device=q.device)
    return 2.0 * (q - lim[:, 0]) / (lim[:, 1] - lim[:, 0]) - 1.0


def unnormalize(x: torch.Tensor) -> torch.Tensor:
    """[-1, 1] (..., 7) -> joint positions [rad] over the real joint limits."""
    lim = torch.tensor(np.array(REAL_JOINT_LIMITS), dtype=x.dtype, device=x.device)
    return (x + 1.0) * 0.5 * (lim[:, 1] - lim[:, 0]) + lim[:, 0]


def quat_to_matrix_torch(q: torch.Tensor) -> torch.Tensor:
    """Quaternions (..., 4) (w, x, y, z), not necessarily unit -> rotation matrices (..., 3, 3)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def _safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0 (error < 1e-6 m)."""
    return torch.sqrt((v * v).sum(-1) + 1e-12) - 1e-6


def _local(points: torch.Tensor, centers: torch.Tensor, quats: torch.Tensor) -> torch.Tensor:
    """points (B, P, 3) in each primitive's frame -> (B, K, P, 3)."""
    rot = quat_to_matrix_torch(quats)  # (B, K, 3, 3): R_prim_in_base
    diff = points[:, None, :, :] - centers[:, :, None, :]  # (B, K, P, 3)
    return diff @ rot  # row-vector form of R^T (p - c)


def cuboid_sdf_torch(points, centers, dims, quats) -> torch.Tensor:
    """Exact signed distance [m] of points to each cuboid, (B, C, P); padding rows get +1e6."""
    local = _local(points, centers, quats)
    d = local.abs() - 0.5 * dims[:, :, None, :]
    outside = _safe_norm(d.clamp_min(0.0))
    inside = d.amax(dim=-1).clamp_max(0.0)
    sdf = outside + inside
    empty = (dims <= 0).any(dim=-1)  # (B, C)
    return sdf.masked_fill(empty[..., None], _FAR)


def cylinder_sdf_torch(points, centers, radii, heights, quats) -> torch.Tensor:
    """Exact signed distance [m] of points to each cylinder (axis local z), (B, Y, P)."""
    local = _local(points, centers, quats)
    radial = torch.sqrt(local[..., 0] ** 2 + local[..., 1] ** 2 + 1e-18)
    dr = radial - radii[..., None]
    dz = local[..., 2].abs() - 0.5 * heights[..., None]
    outside = _safe_norm(torch.stack([dr.clamp_min(0.0), dz.clamp_min(0.0)], dim=-1))
    inside = torch.maximum(dr, dz).clamp_max(0.0)
    sdf = outside + inside
    empty = (radii <= 0) | (heights <= 0)
    return sdf.masked_fill(empty[..., None], _FAR)


def scene_sdf_torch(points: torch.Tensor, batch: dict) -> torch.Tensor:
    """Signed distance [m] of points (B, P, 3) to the nearest primitive of each sample, (B, P)."""
    parts = []
    if batch["cuboid_centers"].shape[1]:
        parts.append(
            cuboid_sdf_torch(points, batch["cuboid_centers"], batch["cuboid_dims"], batch["cuboid_quats"]).amin(1)
        )
    if batch["cylinder_centers"].shape[1]:
        parts.append(
            cylinder_sdf_torch(
                points,
                batch["cylinder_centers"],
                batch["cylinder_radii"],
                batch["cylinder_heights"],
                batch["cylinder_quats"],
            ).amin(1)
        )
    if not parts:
        return torch.full(points.shape[:2], _FAR, dtype=points.dtype, device=points.device)
    return torch.stack(parts).amin(0) if len(parts) > 1 else parts[0]


class RobotPoints(torch.nn.Module):
    """A fixed set of link-local robot surface points moved by differentiable FK.

    Args:
        local: (P, 3) points in their link frames [m].
        link: (P,) index into :data:`robot.kinematics.LINK_NAMES` of each point's link.
    """

    def __init__(self, local: np.ndarray, link: np.ndarray):
        super().__init__()
        local = np.asarray(local, dtype=np.float32)
        link = np.asarray(link, dtype=np.int64)
        if local.ndim != 2 or local.shape[1] != 3 or link.shape != (local.shape[0],):
            raise ValueError(f"local must be (P, 3) and link (P,), got {local.shape} and {link.shape}")
        self.register_buffer("local", torch.from_numpy(local), persistent=False)
        self.register_buffer("link", torch.from_numpy(link), persistent=False)

    @classmethod
    def from_sampler(cls, n: int = 1024, seed: int = 0) -> "RobotPoints":
        """``n`` points drawn once (seeded) from :meth:`robot.surface.RobotPointSampler.link_points`."""
        from training.pointcloud import robot_link_pool

        local, link = robot_link_pool()
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(local), size=min(n, len(local)), replace=False)
        return cls(local[np.sort(pick)], link[np.sort(pick)])

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """q (B, 7) [rad] -> points (B, P, 3) in the base frame; differentiable in q."""
        frames = fk_torch(q)  # (B, L, 4, 4)
        t = frames[:, self.link]  # (B, P, 4, 4)
        local = self.local.to(q.dtype)
        return (t[..., :3, :3] @ local[None, :, :, None]).squeeze(-1) + t[..., :3, 3]


def policy_losses(
    prediction: torch.Tensor,
    batch: dict,
    robot_points: RobotPoints,
    weights: LossWeights = LossWeights(),
) -> dict[str, torch.Tensor]:
    """The MπNets training losses.

    Args:
        prediction: (B, 7) predicted next configuration, normalised to [-1, 1].
        batch: a collated :class:`training.TrajectoryStream` batch (``supervision`` and the padded
            primitive tensors).
        robot_points: the fixed robot point set.
        weights: term weights and margin.

    Returns:
        dict with ``loss`` (weighted sum), ``point_match`` and ``collision`` (unweighted), scalars.
    """
    pred = robot_points(unnormalize(prediction.float()))
    target = robot_points(unnormalize(batch["supervision"].float())).detach()
    point_match = F.mse_loss(pred, target) + F.l1_loss(pred, target)
    sdf = scene_sdf_torch(pred, batch)
    collision = (weights.margin - sdf).clamp_min(0.0).mean()
    loss = weights.point_match * point_match + weights.collision * collision
    return {"loss": loss, "point_match": point_match, "collision": collision}
