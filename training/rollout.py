"""Closed-loop rollouts of the policy and the paper's metrics (appendix H) over a split.

Rollout (batched over problems): start at a problem's first configuration; at every step build
the cloud (robot points at the current configuration, resampled each step; obstacle and target
points sampled once per problem), predict the normalised displacement, take
``q ← unnormalise(clamp(normalise(q) + δ, -1, 1))``; stop a problem once its ``right_gripper`` is
within 1 cm and 15° of the target, or after 150 steps.

Metrics per trajectory (:func:`evaluate_trajectory`): final position / orientation error, env and
self collision at the waypoints with :class:`robot.collision.ensemble.CollisionEnsemble` in
``mode="all"`` (a collision only when every checker agrees, as in the paper), joint-limit
violations, target-volume check (final hand inside the goal's support volume and outside its
negative volumes; :func:`evaluate_split` reads them from the shard, none for a tabletop / neutral
goal or a shard written before volumes were stored), SPARC of
the joint and EE speed (paper's "smooth": both below −1.6, dt 0.08 s), and success. The same
evaluator scores the dataset's own (expert) trajectories (``policy=None``), so rollout and expert
tables line up with the paper's Tables 1–3.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from robot.kinematics import eef_pose
from robot.primitives import Obstacles
from robot.transforms import pose7_to_matrix
from training.pointcloud import FaceTable, PointCloudSampler
from training.stream import PRIMITIVE_KEYS, normalize_np, unnormalize_np

__all__ = [
    "RolloutConfig",
    "rollout",
    "evaluate_trajectory",
    "summarize",
    "evaluate_split",
    "SUMMARY_KEYS",
]

#: Keys of :func:`summarize` (percentages over the evaluated problems unless named otherwise).
SUMMARY_KEYS = (
    "problems",
    "success_pct",
    "env_collision_pct",
    "self_collision_pct",
    "joint_limit_pct",
    "wrong_volume_pct",
    "within_1cm_pct",
    "within_5cm_pct",
    "within_15deg_pct",
    "within_30deg_pct",
    "smooth_pct",
    "time_per_step_s",
    "mean_steps",
)


@dataclass(frozen=True)
class RolloutConfig:
    """Limits of a closed-loop rollout and the success thresholds (the paper's)."""

    max_steps: int = 150
    position_tolerance_m: float = 0.01
    rotation_tolerance_deg: float = 15.0

    def __post_init__(self):
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if not (self.position_tolerance_m > 0 and self.rotation_tolerance_deg > 0):
            raise ValueError(f"tolerances must be > 0, got {self}")


def _errors(q: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ee = eef_pose(q)
    pos = np.linalg.norm(ee[:, :3, 3] - targets[:, :3, 3], axis=1)
    rel = np.einsum("bji,bjk->bik", ee[:, :3, :3], targets[:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return pos, np.degrees(np.arccos(cos))


@torch.no_grad()
def rollout(
    policy: torch.nn.Module,
    start: np.ndarray,
    targets: np.ndarray,
    faces: FaceTable,
    scene: np.ndarray,
    *,
    sampler: PointCloudSampler | None = None,
    config: RolloutConfig = RolloutConfig(),
    rng: np.random.Generator | None = None,
    device: str | torch.device = "cpu",
) -> tuple[list[np.ndarray], float]:
    """Roll the policy out for B problems at once.

    Args:
        policy: (point_cloud (B, N, 4), configuration (B, 7)) -> normalised displacement (B, 7).
        start: (B, 7) start configurations [rad].
        targets: (B, 4, 4) T_target_in_base (right_gripper).
        faces: face table holding the problems' scenes; ``scene`` (B,) rows of it.
        sampler: point-cloud layout (default: the paper's 2048 / 4096 / 128).
        config: step limit and stop tolerances.
        rng: generator of the points (default seeded 0).

    Returns:
        (trajectories, seconds per policy step): trajectory b is (T_b, 7) [rad] including the
        start, T_b ≤ max_steps + 1.
    """
    sampler = sampler or PointCloudSampler()
    rng = rng or np.random.default_rng(0)
    policy.eval()
    start = np.asarray(start, np.float64)
    targets = np.asarray(targets, np.float64)
    b = start.shape[0]
    nr, no = sampler.num_robot, sampler.num_obstacle
    cloud = np.empty((b, sampler.num_points, 4), np.float32)
    cloud[..., 3] = sampler.labels()
    cloud[:, nr : nr + no, :3] = faces.sample(scene, no, rng, allocation=sampler.obstacle_allocation)
    sampler.target(targets, rng, out=cloud[:, nr + no :, :3])
    q = start.copy()
    paths = [[q[i].copy()] for i in range(b)]
    pos, rot = _errors(q, targets)
    active = ~((pos < config.position_tolerance_m) & (rot < config.rotation_tolerance_deg))
    steps, elapsed = 0, 0.0
    for _ in range(config.max_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        t0 = time.perf_counter()
        robot = sampler.robot(q[idx], rng)
        cloud[idx, :nr, :3] = robot
        pc = torch.from_numpy(cloud[idx]).to(device)
        x = torch.from_numpy(normalize_np(q[idx]).astype(np.float32)).to(device)
        delta = policy(pc, x).float()
        nxt = torch.clamp(x + delta, -1.0, 1.0).cpu().numpy().astype(np.float64)
        elapsed += time.perf_counter() - t0
        steps += 1
        q[idx] = unnormalize_np(nxt)
        for j, i in enumerate(idx):
            paths[i].append(q[i].copy())
        pos, rot = _errors(q[idx], targets[idx])
        done = (pos < config.position_tolerance_m) & (rot < config.rotation_tolerance_deg)
        active[idx[done]] = False
    return [np.array(p) for p in paths], elapsed / max(steps, 1)


def evaluate_trajectory(
    trajectory: np.ndarray,
    target: np.ndarray,
    ensemble,
    *,
    volume=None,
    negative_volumes=(),
    config: RolloutConfig = RolloutConfig(),
) -> dict:
    """The paper's per-trajectory metrics.

    Args:
        trajectory: (T, 7) [rad].
        target: (4, 4) T_target_in_base.
        ensemble: a collision checker with ``env_collision(q, mode)`` and ``self_collision(q, mode)``
            (normally :class:`robot.collision.ensemble.CollisionEnsemble` of the scene).
        volume, negative_volumes: optional target volume (a Cuboid-like with center, dims, quat)
            the final EE must be inside, and volumes it must be outside.

    Returns:
        dict: success, env_collision, self_collision, joint_limit, position_error_m,
        rotation_error_deg, right_volume, smooth, steps, and the index's metric keys.
    """
    from experts.metrics import is_smooth_paper, pose_errors, trajectory_metrics
    from experts.verify import points_in_cuboid, within_limits

    traj = np.asarray(trajectory, np.float64)
    if traj.ndim != 2 or traj.shape[1] != 7 or len(traj) < 1:
        raise ValueError(f"trajectory must be (T, 7), got {traj.shape}")
    full = traj if len(traj) >= 2 else np.repeat(traj, 2, axis=0)
    metrics = trajectory_metrics(full, target)
    final_ee = eef_pose(traj[-1])
    pos, rot = pose_errors(final_ee, np.asarray(target, np.float64))
    env = bool(np.any(ensemble.env_collision(traj, mode="all")))
    selfc = bool(np.any(ensemble.self_collision(traj, mode="all")))
    limit = not bool(np.all(within_limits(traj)))
    right_volume = True
    p = final_ee[:3, 3][None]
    if volume is not None:
        right_volume &= bool(points_in_cuboid(p, volume)[0])
    for neg in negative_volumes:
        right_volume &= not bool(points_in_cuboid(p, neg)[0])
    success = (
        pos < config.position_tolerance_m
        and rot < config.rotation_tolerance_deg
        and right_volume
        and not env
        and not selfc
        and not limit
    )
    return {
        **metrics,
        "success": bool(success),
        "env_collision": env,
        "self_collision": selfc,
        "joint_limit": limit,
        "position_error_m": pos,
        "rotation_error_deg": rot,
        "right_volume": right_volume,
        "smooth": is_smooth_paper(metrics["sparc_joint"], metrics["sparc_ee"]),
        "steps": int(len(traj) - 1),
    }


def summarize(rows: list[dict], time_per_step_s: float = float("nan")) -> dict:
    """Aggregate :func:`evaluate_trajectory` rows into the paper's table columns (percentages)."""
    n = len(rows)

    def pct(f) -> float:
        return 100.0 * sum(bool(f(r)) for r in rows) / n if n else float("nan")

    return {
        "problems": n,
        "success_pct": pct(lambda r: r["success"]),
        "env_collision_pct": pct(lambda r: r["env_collision"]),
        "self_collision_pct": pct(lambda r: r["self_collision"]),
        "joint_limit_pct": pct(lambda r: r["joint_limit"]),
        "wrong_volume_pct": pct(lambda r: not r["right_volume"]),
        "within_1cm_pct": pct(lambda r: r["position_error_m"] < 0.01),
        "within_5cm_pct": pct(lambda r: r["position_error_m"] < 0.05),
        "within_15deg_pct": pct(lambda r: r["rotation_error_deg"] < 15.0),
        "within_30deg_pct": pct(lambda r: r["rotation_error_deg"] < 30.0),
        "smooth_pct": pct(lambda r: r["smooth"]),
        "time_per_step_s": float(time_per_step_s),
        "mean_steps": float(np.mean([r["steps"] for r in rows])) if n else float("nan"),
    }


def evaluate_split(
    path_or_url: str,
    split: str = "test",
    policy: torch.nn.Module | None = None,
    *,
    limit: int | None = None,
    batch_size: int = 16,
    config: RolloutConfig = RolloutConfig(),
    device: str | torch.device = "cpu",
    seed: int = 0,
    storage_options: dict | None = None,
) -> tuple[list[dict], dict]:
    """Score a split: roll out ``policy`` from each trajectory's start, or, with ``policy=None``,
    score the stored (expert) trajectories themselves. Success includes the volume test with the
    trajectory's stored goal support volume and negative volumes (schemas.reader.Shard.volumes).

    Returns:
        (per-problem rows with ``problem_id``, summary from :func:`summarize`).
    """
    from robot.collision.ensemble import CollisionEnsemble
    from schemas.reader import open_dataset, trajectory_volumes

    ds = open_dataset(path_or_url, storage_options)
    rng = np.random.default_rng(seed)
    sampler = PointCloudSampler() if policy is not None else None
    rows: list[dict] = []
    step_times: list[float] = []
    ensemble = None
    for entry in ds.shards(split):
        if limit is not None and len(rows) >= limit:
            break
        shard = ds.open_shard(entry)
        traj = shard.read("trajectories")
        pids = shard.read("problem_id")
        scene_row = shard.read("scene_row").astype(np.int64)
        targets = pose7_to_matrix(shard.read("target_pose").astype(np.float64)) if len(traj) else np.zeros((0, 4, 4))
        prims = {k: shard.read(k) for k in PRIMITIVE_KEYS}
        volumes = shard.volume_arrays()  # "no volumes" for a shard written before they existed
        take = len(traj) if limit is None else min(len(traj), limit - len(rows))
        order = np.argsort(scene_row[:take], kind="stable")
        if policy is not None:
            faces = FaceTable.from_arrays(*(prims[k] for k in PRIMITIVE_KEYS))
            paths = [None] * take
            for lo in range(0, take, batch_size):
                sel = order[lo : lo + batch_size]
                got, dt = rollout(
                    policy, traj[sel, 0], targets[sel], faces, scene_row[sel],
                    sampler=sampler, config=config, rng=rng, device=device,
                )
                step_times.append(dt)
                for i, p in zip(sel, got):
                    paths[i] = p
        else:
            paths = [traj[i].astype(np.float64) for i in range(take)]
        current = None
        for i in order:
            if scene_row[i] != current:
                current = scene_row[i]
                obstacles = Obstacles.from_arrays(*(prims[k][current] for k in PRIMITIVE_KEYS))
                if ensemble is None:
                    ensemble = CollisionEnsemble(obstacles)
                else:
                    ensemble.set_obstacles(obstacles)
            volume, negatives = trajectory_volumes(volumes, int(i))
            row = evaluate_trajectory(paths[i], targets[i], ensemble, volume=volume,
                                      negative_volumes=negatives, config=config)
            row["problem_id"] = int(pids[i])
            rows.append(row)
    if ensemble is not None:
        ensemble.close()
    return rows, summarize(rows, float(np.mean(step_times)) if step_times else float("nan"))
