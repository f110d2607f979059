"""Closed-loop rollouts of the policy and the paper's metrics (appendix H) over a split, judged by
the experts' own verification.

Rollout (batched over problems, :func:`rollout`): start at a problem's first configuration; at
every step build the clouds of all still-active problems (robot points at the current
configuration, resampled each step; obstacle and target points sampled once per problem), run
*one* batched forward pass, take ``q ← unnormalise(clamp(normalise(q) + δ, -1, 1))``; a problem
stops once its ``right_gripper`` is within 1 cm and 15° of the target (``stop_at_target``), or after
``max_steps`` (150) steps.

Judging (:func:`evaluate_trajectory`): the rolled-out trajectory goes through
:func:`experts.verify.verify`, the very gate every expert trajectory passed before it was stored,
so **success means "verify returns no error code"**, exactly the experts' acceptance:
env / self collision certified over the continuous polyline (:mod:`experts.certificate`: spheres,
then pybullet's hulls; the environment at the 2 mm margin, ``low_clearance`` below it: stricter than
the paper's waypoint check "only when the checkers agree"), joint limits, final position < 1 cm and orientation
< 15° from the stored ``target_pose``, the hand inside the goal's support volume and outside its
negative volumes (read from the shard; none for a tabletop / neutral goal or a shard written before
volumes were stored), and max jerk ≤ 0.15 rad. The per-trajectory metrics are
:func:`experts.metrics.trajectory_metrics` (the index's columns) and the paper's "smooth"
(:func:`experts.metrics.is_smooth_paper`). The collision checkers (:class:`SceneCheckers`) are built
once and switched per scene. :func:`evaluate_split` judges all rollouts of a scene at once
(:func:`evaluate_scene`, :func:`experts.verify.verify_batch`): one sphere call over every waypoint
of every rollout, then pybullet at each rollout's deepest sphere overlap, decides the self-colliding
ones (the certificate would stop on that contact too); the rest is ``verify``'s own steps, so the
rows equal :func:`evaluate_trajectory`'s (tests/training/test_rollout_batch.py).

The same evaluator scores the dataset's own (expert) trajectories (``policy=None``), and
:class:`ExpertReplay` is a "policy" that replays the stored trajectories through the closed loop,
so a rollout of it must score exactly what the experts scored (tests/training/test_rollout.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from experts import result as rc
from robot.kinematics import eef_pose
from robot.primitives import Obstacles
from robot.transforms import pose7_to_matrix
from training.pointcloud import FaceTable, PointCloudSampler, gripper_pool
from training.stream import PRIMITIVE_KEYS, normalize_np, unnormalize_np

__all__ = [
    "RolloutConfig",
    "SceneCheckers",
    "ExpertReplay",
    "rollout",
    "evaluate_trajectory",
    "evaluate_scene",
    "summarize",
    "evaluate_split",
    "load_split_problems",
    "SplitProblems",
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
    "high_jerk_pct",
    "within_1cm_pct",
    "within_5cm_pct",
    "within_15deg_pct",
    "within_30deg_pct",
    "smooth_pct",
    "position_error_cm_median",
    "orientation_error_deg_median",
    "time_per_step_s",
    "mean_steps",
)


@dataclass(frozen=True)
class RolloutConfig:
    """Limits of a closed-loop rollout and the success thresholds (the paper's and the verifier's)."""

    # policy steps at most per problem
    max_steps: int = 150
    # success (and stop) tolerances: final right_gripper position [m] and orientation [deg]
    position_tolerance_m: float = 0.01
    rotation_tolerance_deg: float = 15.0
    # stop a problem as soon as it is within both tolerances (False: always run max_steps)
    stop_at_target: bool = True
    # problems per batched forward pass (0: all active problems at once)
    forward_batch: int = 0

    def __post_init__(self):
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if not (self.position_tolerance_m > 0 and self.rotation_tolerance_deg > 0):
            raise ValueError(f"tolerances must be > 0, got {self}")
        if self.forward_batch < 0:
            raise ValueError(f"forward_batch must be >= 0, got {self.forward_batch}")

    def verify_config(self):
        """The :class:`experts.verify.VerifyConfig` that judges a rollout (its defaults + these tolerances)."""
        from experts.verify import VerifyConfig

        return VerifyConfig(position_tolerance_m=self.position_tolerance_m,
                            orientation_tolerance_deg=self.rotation_tolerance_deg)


class SceneCheckers:
    """The verifier's collision checkers for one scene at a time.

    The sphere screen (:func:`experts.verify.self_screen_checker`) is rebuilt per scene (cheap); the
    mesh ensemble (pybullet + FCL) is created once, on first need, and switched to the current scene
    only when a configuration reaches the meshes.
    """

    def __init__(self, obstacles: Obstacles):
        self._ensemble = None
        self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles: Obstacles) -> None:
        from experts.verify import self_screen_checker

        self.obstacles = obstacles
        self.screen = self_screen_checker(obstacles)

    def ensemble(self):
        """The CollisionEnsemble of the current scene (created or switched on demand)."""
        from robot.collision.ensemble import CollisionEnsemble

        if self._ensemble is None:
            self._ensemble = CollisionEnsemble(self.obstacles)
        elif self._ensemble.obstacles is not self.obstacles:
            self._ensemble.set_obstacles(self.obstacles)
        return self._ensemble

    def close(self) -> None:
        if self._ensemble is not None:
            self._ensemble.close()
            self._ensemble = None


def _errors(q: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ee = eef_pose(q)
    pos = np.linalg.norm(ee[:, :3, 3] - targets[:, :3, 3], axis=1)
    rel = np.einsum("bji,bjk->bik", ee[:, :3, :3], targets[:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return pos, np.degrees(np.arccos(cos))


def _scene_clouds(sampler: PointCloudSampler, targets: np.ndarray, faces: FaceTable, scene: np.ndarray,
                  rng: np.random.Generator) -> np.ndarray:
    """(B, N, 4) float32 clouds with labels, obstacle and target points filled (drawn once per
    problem); the robot rows are left for every step to fill."""
    nr, no = sampler.num_robot, sampler.num_obstacle
    cloud = np.empty((len(targets), sampler.num_points, 4), np.float32)
    cloud[..., 3] = sampler.labels()
    cloud[:, nr : nr + no, :3] = faces.sample(scene, no, rng, allocation=sampler.obstacle_allocation)
    sampler.target(targets, rng, out=cloud[:, nr + no :, :3])
    return cloud


def _at_target(q: np.ndarray, targets: np.ndarray, config: RolloutConfig) -> np.ndarray:
    """(B,) bool: the right_gripper at q is within both tolerances of its target."""
    pos, rot = _errors(q, targets)
    return (pos < config.position_tolerance_m) & (rot < config.rotation_tolerance_deg)


def _policy_step(policy: torch.nn.Module, cloud: np.ndarray, q: np.ndarray, chunk: int, device) -> np.ndarray:
    """One closed-loop step of B problems, ``chunk`` per forward pass:
    q ← unnormalise(clamp(normalise(q) + δ, -1, 1)) [rad], (B, 7)."""
    x_all = normalize_np(q).astype(np.float32)
    nxt = np.empty_like(x_all)
    for lo in range(0, len(q), chunk):
        pc = torch.from_numpy(cloud[lo : lo + chunk]).to(device)
        x = torch.from_numpy(x_all[lo : lo + chunk]).to(device)
        delta = policy(pc, x).float()
        nxt[lo : lo + chunk] = torch.clamp(x + delta, -1.0, 1.0).cpu().numpy()
    return unnormalize_np(nxt)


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
    """Roll the policy out for B problems at once (one forward pass per step for all active ones).

    Args:
        policy: (point_cloud (B, N, 4), configuration (B, 7)) -> normalised displacement (B, 7).
        start: (B, 7) start configurations [rad].
        targets: (B, 4, 4) T_target_in_base (right_gripper).
        faces: face table holding the problems' scenes; ``scene`` (B,) rows of it.
        sampler: point-cloud layout (default: the paper's 2048 / 4096 / 128).
        config: step limit, stop tolerances, forward batch.
        rng: generator of the points (default seeded 0).
        device: where the policy runs.

    Returns:
        (trajectories, seconds per policy step): trajectory b is (T_b, 7) [rad] including the
        start, T_b ≤ max_steps + 1; a step's time covers cloud building and the forward pass of
        every active problem.
    """
    sampler = sampler or PointCloudSampler()
    rng = rng or np.random.default_rng(0)
    policy.eval()
    start = np.asarray(start, np.float64)
    targets = np.asarray(targets, np.float64)
    b = start.shape[0]
    cloud = _scene_clouds(sampler, targets, faces, scene, rng)
    q = start.copy()
    paths = np.empty((b, config.max_steps + 1, 7))
    paths[:, 0] = q
    length = np.ones(b, np.int64)
    active = np.ones(b, bool)
    if config.stop_at_target:
        active = ~_at_target(q, targets, config)
    steps, elapsed = 0, 0.0
    for _ in range(config.max_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        t0 = time.perf_counter()
        cloud[idx, : sampler.num_robot, :3] = sampler.robot(q[idx], rng)
        q[idx] = _policy_step(policy, cloud[idx], q[idx], config.forward_batch or b, device)
        elapsed += time.perf_counter() - t0
        steps += 1
        paths[idx, length[idx]] = q[idx]
        length[idx] += 1
        if config.stop_at_target:
            active[idx[_at_target(q[idx], targets[idx], config)]] = False
    return [paths[i, : length[i]] for i in range(b)], elapsed / max(steps, 1)


class ExpertReplay(torch.nn.Module):
    """A stand-in policy that replays stored trajectories through the closed loop.

    For each input it finds the stored trajectory the rollout is on — its target (the centroid of
    the cloud's target points against each trajectory's target, within ``target_tolerance_m``) and
    the nearest stored waypoint to the input configuration (ties: the latest timestep) — and
    returns the normalised step to that trajectory's next waypoint (the last one repeats). Rolled out
    with ``RolloutConfig(max_steps=T - 1, stop_at_target=False)`` it reproduces every stored
    trajectory to float32 precision, so its scores must equal the stored trajectories' scores.

    Args:
        trajectories: (N, T, 7) [rad].
        targets: (N, 4, 4) T_target_in_base of each.
        num_robot, num_obstacle: the cloud layout (target points follow them).
    """

    def __init__(self, trajectories: np.ndarray, targets: np.ndarray, *, num_robot: int = 2048,
                 num_obstacle: int = 4096, target_tolerance_m: float = 0.02):
        super().__init__()
        traj = np.asarray(trajectories, np.float64)
        n, t = traj.shape[:2]
        nxt = np.concatenate([traj[:, 1:], traj[:, -1:]], axis=1)
        centre = gripper_pool().astype(np.float64).mean(axis=0)
        tgt = np.asarray(targets, np.float64)
        self.register_buffer("waypoints", torch.tensor(normalize_np(traj).reshape(n * t, 7), dtype=torch.float32))
        self.register_buffer("following", torch.tensor(normalize_np(nxt).reshape(n * t, 7), dtype=torch.float32))
        self.register_buffer("centres", torch.tensor(tgt[:, :3, :3] @ centre + tgt[:, :3, 3], dtype=torch.float32))
        self.register_buffer("timestep", torch.arange(t).repeat(n).float())
        self.steps, self.offset, self.tolerance = t, num_robot + num_obstacle, target_tolerance_m

    def forward(self, point_cloud: torch.Tensor, configuration: torch.Tensor) -> torch.Tensor:
        centre = point_cloud[:, self.offset :, :3].mean(dim=1)  # (B, 3)
        same_target = torch.cdist(centre, self.centres) < self.tolerance  # (B, N)
        allowed = same_target.repeat_interleave(self.steps, dim=1)  # (B, N T)
        dist = torch.cdist(configuration, self.waypoints, compute_mode="donot_use_mm_for_euclid_dist")  # exact
        dist = torch.where(allowed, dist, torch.full_like(dist, float("inf")))
        near = dist <= dist.min(dim=1, keepdim=True).values + 1e-6
        # among equal waypoints the latest: a repeated waypoint must not trap the replay
        pick = torch.where(near, self.timestep, torch.full_like(dist, -1.0)).argmax(dim=1)
        return self.following[pick] - configuration


def evaluate_trajectory(
    trajectory: np.ndarray,
    target: np.ndarray,
    checkers: SceneCheckers,
    *,
    volume=None,
    negative_volumes=(),
    config: RolloutConfig = RolloutConfig(),
) -> dict:
    """Verify one trajectory as the experts' trajectories are verified, plus the paper's metrics.

    Args:
        trajectory: (T, 7) [rad], T ≥ 1.
        target: (4, 4) T_target_in_base (the requested right_gripper pose).
        checkers: :class:`SceneCheckers` of the trajectory's scene.
        volume, negative_volumes: optional goal support volume (center, dims, quat) the final hand
            must be inside, and volumes it must be outside.
        config: tolerances (the verifier's position / orientation thresholds).

    Returns:
        dict: error_codes (tuple of :mod:`experts.result` codes), success (no code), env_collision,
        self_collision, joint_limit, high_jerk, right_volume, position_error_m, rotation_error_deg,
        smooth, steps, and the index's metric keys (:data:`experts.metrics.METRIC_KEYS`).
    """
    from experts.verify import verify

    traj, target, problem = _problem(trajectory, target, checkers, volume, negative_volumes)
    codes = verify(traj, problem, config=config.verify_config(), spheres=checkers.screen,
                   self_screen=checkers.screen, ensemble_factory=checkers.ensemble)
    return _row(traj, target, codes)


def evaluate_scene(
    trajectories: list[np.ndarray],
    targets: np.ndarray,
    checkers: SceneCheckers,
    *,
    volumes: list | None = None,
    config: RolloutConfig = RolloutConfig(),
) -> list[dict]:
    """:func:`evaluate_trajectory` of many trajectories of one scene at once (the same rows).

    Judged by :func:`experts.verify.verify_batch`: one batched self-collision screen over all
    waypoints of all the trajectories (spheres, then pybullet at each one's deepest sphere overlap)
    decides the self-colliding ones; everything else is ``verify``'s own steps.

    Args:
        trajectories: B arrays (T_b, 7) [rad], T_b ≥ 1.
        targets: (B, 4, 4) T_target_in_base.
        checkers: :class:`SceneCheckers` of the scene.
        volumes: B pairs (volume or None, negative volumes) (default: none).
        config: tolerances.

    Returns:
        B rows as :func:`evaluate_trajectory` returns them.
    """
    from experts.verify import verify_batch

    volumes = volumes if volumes is not None else [(None, ())] * len(trajectories)
    made = [_problem(t, g, checkers, v, n) for t, g, (v, n) in zip(trajectories, targets, volumes)]
    reports = verify_batch([m[0] for m in made], [m[2] for m in made], config=config.verify_config(),
                           spheres=checkers.screen, self_screen=checkers.screen, ensemble_factory=checkers.ensemble)
    return [_row(m[0], m[1], r.codes) for m, r in zip(made, reports)]


def _problem(trajectory, target, checkers: SceneCheckers, volume, negative_volumes):
    """(trajectory (T, 7) float64, target (4, 4), the PlanningProblem it is judged as)."""
    from scenes.problem import Candidate, PlanningProblem

    traj = np.asarray(trajectory, np.float64)
    if traj.ndim != 2 or traj.shape[1] != 7 or len(traj) < 1:
        raise ValueError(f"trajectory must be (T, 7), got {traj.shape}")
    target = np.asarray(target, np.float64)
    goal = Candidate(config=traj[-1], pose=target, volume=volume, negative_volumes=tuple(negative_volumes))
    return traj, target, PlanningProblem(start_config=traj[0], goal=goal, obstacles=checkers.obstacles)


def _row(traj: np.ndarray, target: np.ndarray, codes: tuple) -> dict:
    """A judged trajectory's row: its error codes, the flags, the paper's and the index's metrics."""
    from experts.metrics import is_smooth_paper, trajectory_metrics

    # SPARC needs two speed samples: a shorter trajectory (e.g. stopped at once) holds its last pose
    full = traj if len(traj) >= 3 else np.concatenate([traj, np.repeat(traj[-1:], 3 - len(traj), axis=0)])
    metrics = trajectory_metrics(full, target)
    return {
        **metrics,
        "error_codes": codes,
        "success": not codes,
        "env_collision": rc.ENV_COLLISION in codes,
        "self_collision": rc.SELF_COLLISION in codes,
        "joint_limit": rc.JOINT_LIMIT in codes,
        "high_jerk": rc.HIGH_JERK in codes,
        "right_volume": rc.WRONG_VOLUME not in codes,
        "position_error_m": metrics["final_position_error_m"],
        "rotation_error_deg": metrics["final_rotation_error_deg"],
        "smooth": is_smooth_paper(metrics["sparc_joint"], metrics["sparc_ee"]),
        "steps": int(len(traj) - 1),
    }


def summarize(rows: list[dict], time_per_step_s: float = float("nan")) -> dict:
    """Aggregate :func:`evaluate_trajectory` rows into the paper's table columns (percentages;
    medians of the final position error [cm] and orientation error [deg])."""
    n = len(rows)

    def pct(key, value=True) -> float:
        return 100.0 * sum(bool(r[key]) == value for r in rows) / n if n else float("nan")

    pos = np.array([r["position_error_m"] for r in rows], np.float64)
    rot = np.array([r["rotation_error_deg"] for r in rows], np.float64)
    return {
        "problems": n,
        "success_pct": pct("success"),
        "env_collision_pct": pct("env_collision"),
        "self_collision_pct": pct("self_collision"),
        "joint_limit_pct": pct("joint_limit"),
        "wrong_volume_pct": pct("right_volume", False),
        "high_jerk_pct": pct("high_jerk") if all("high_jerk" in r for r in rows) else float("nan"),
        "within_1cm_pct": 100.0 * float(np.mean(pos < 0.01)) if n else float("nan"),
        "within_5cm_pct": 100.0 * float(np.mean(pos < 0.05)) if n else float("nan"),
        "within_15deg_pct": 100.0 * float(np.mean(rot < 15.0)) if n else float("nan"),
        "within_30deg_pct": 100.0 * float(np.mean(rot < 30.0)) if n else float("nan"),
        "smooth_pct": pct("smooth"),
        "position_error_cm_median": 100.0 * float(np.median(pos)) if n else float("nan"),
        "orientation_error_deg_median": float(np.median(rot)) if n else float("nan"),
        "time_per_step_s": float(time_per_step_s),
        "mean_steps": float(np.mean([r["steps"] for r in rows])) if n else float("nan"),
    }


@dataclass(frozen=True)
class SplitProblems:
    """The stored problems of one shard of a split, in storage order (what a rollout needs).

    Attributes:
        shard: shard id.
        trajectories: (n, 50, 7) [rad] the expert trajectories.
        targets: (n, 4, 4) T_target_in_base.
        problem_id: (n,); scene_row: (n,) rows of ``primitives``.
        primitives: the shard's padded primitive arrays (training.stream.PRIMITIVE_KEYS).
        volumes: the shard's volume arrays (``schemas.reader.Shard.volume_arrays``).
    """

    shard: str
    trajectories: np.ndarray
    targets: np.ndarray
    problem_id: np.ndarray
    scene_row: np.ndarray
    primitives: dict
    volumes: dict


def load_split_problems(path_or_url: str, split: str = "test", *, limit: int | None = None,
                        storage_options: dict | None = None) -> list[SplitProblems]:
    """Read a split's stored problems shard by shard (at most ``limit`` trajectories in all)."""
    from schemas.reader import open_dataset

    ds = open_dataset(path_or_url, storage_options)
    out: list[SplitProblems] = []
    total = 0
    for entry in ds.shards(split):
        if limit is not None and total >= limit:
            break
        shard = ds.open_shard(entry)
        traj = shard.read("trajectories")
        take = len(traj) if limit is None else min(len(traj), limit - total)
        if take == 0:
            continue
        pose7 = shard.read("target_pose")[:take].astype(np.float64)
        out.append(SplitProblems(
            shard=shard.id,
            trajectories=traj[:take].astype(np.float64),
            targets=pose7_to_matrix(pose7),
            problem_id=shard.read("problem_id")[:take],
            scene_row=shard.read("scene_row")[:take].astype(np.int64),
            primitives={k: shard.read(k) for k in PRIMITIVE_KEYS},
            volumes=shard.volume_arrays(),
        ))
        total += take
    return out


def _policy_paths(policy, part: SplitProblems, batch_size: int, sampler, config: RolloutConfig,
                  rng: np.random.Generator, device) -> tuple[list[np.ndarray], list[float]]:
    """Roll ``policy`` out on one shard's problems, ``batch_size`` at once in scene order: (the
    trajectories in storage order, the seconds per step of each batch)."""
    n = len(part.trajectories)
    order = np.argsort(part.scene_row, kind="stable")
    faces = FaceTable.from_arrays(*(part.primitives[k] for k in PRIMITIVE_KEYS))
    paths: list = [None] * n
    times: list[float] = []
    for lo in range(0, n, batch_size):
        sel = order[lo : lo + batch_size]
        got, dt = rollout(policy, part.trajectories[sel, 0], part.targets[sel], faces, part.scene_row[sel],
                          sampler=sampler, config=config, rng=rng, device=device)
        times.append(dt)
        for i, p in zip(sel, got):
            paths[i] = p
    return paths, times


def _judge_part(part: SplitProblems, paths: list, checkers: SceneCheckers | None, config: RolloutConfig,
                rows: list[dict]) -> SceneCheckers | None:
    """Append the :func:`evaluate_trajectory` row of every path of one shard to ``rows`` (in scene
    order, all paths of a scene judged at once by :func:`evaluate_scene`); returns the checkers
    (created on first need, switched per scene)."""
    from schemas.reader import trajectory_volumes

    order = np.argsort(part.scene_row, kind="stable")
    cuts = np.flatnonzero(np.diff(part.scene_row[order])) + 1
    for group in np.split(order, cuts):
        scene = part.scene_row[group[0]]
        obstacles = Obstacles.from_arrays(*(part.primitives[k][scene] for k in PRIMITIVE_KEYS))
        if checkers is None:
            checkers = SceneCheckers(obstacles)
        else:
            checkers.set_obstacles(obstacles)
        volumes = [trajectory_volumes(part.volumes, int(i)) for i in group]
        got = evaluate_scene([paths[i] for i in group], part.targets[group], checkers, volumes=volumes, config=config)
        for i, row in zip(group, got):
            row["problem_id"] = int(part.problem_id[i])
            row["shard"] = part.shard
            rows.append(row)
    return checkers


def evaluate_split(
    path_or_url: str,
    split: str = "test",
    policy: torch.nn.Module | None = None,
    *,
    limit: int | None = None,
    batch_size: int = 256,
    config: RolloutConfig = RolloutConfig(),
    device: str | torch.device = "cpu",
    seed: int = 0,
    storage_options: dict | None = None,
    sampler: PointCloudSampler | None = None,
    problems: list[SplitProblems] | None = None,
) -> tuple[list[dict], dict]:
    """Score a split: roll out ``policy`` from each stored trajectory's start towards its target,
    ``batch_size`` problems at once, or, with ``policy=None``, score the stored (expert) trajectories
    themselves; both are judged by :func:`evaluate_trajectory` (the experts' verification).

    Args:
        problems: the split already read by :func:`load_split_problems` (saves re-reading it when
            evaluating several policies); read from ``path_or_url`` when None.
        sampler: the rollout's point-cloud layout (default the paper's 2048 / 4096 / 128).
        seed: seed of the rollout's points.

    Returns:
        (per-problem rows with ``problem_id`` and ``shard``, summary from :func:`summarize`).
    """
    if problems is None:
        problems = load_split_problems(path_or_url, split, limit=limit, storage_options=storage_options)
    rng = np.random.default_rng(seed)
    sampler = sampler or (PointCloudSampler() if policy is not None else None)
    rows: list[dict] = []
    step_times: list[float] = []
    checkers = None
    for part in problems:
        if policy is not None:
            paths, times = _policy_paths(policy, part, batch_size, sampler, config, rng, device)
            step_times += times
        else:
            paths = list(part.trajectories)
        checkers = _judge_part(part, paths, checkers, config, rows)
    if checkers is not None:
        checkers.close()
    return rows, summarize(rows, float(np.mean(step_times)) if step_times else float("nan"))
