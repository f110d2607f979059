"""Small synthetic datasets in the real format, for the training tests and benchmarks.

Scenes and index rows come from :func:`schemas.synthetic.synthetic_shard` (random boxes and
cylinders); trajectories are replaced by smooth (minimum-jerk) joint-space motions inside the real
joint limits, and each target pose is the ``right_gripper`` pose of the trajectory's last
configuration, so a policy can learn them and a rollout can reach them. Deterministic in ``seed``.
Written through :class:`schemas.writer.DatasetWriter`. Not used by the pipeline itself.
"""

from __future__ import annotations

import os

import numpy as np

from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.transforms import matrix_to_pose7

__all__ = ["PROFILES", "smooth_trajectories", "write_synthetic_dataset"]

#: Time profiles of the synthetic motions, by name: path fraction s(u) ∈ [0, 1] at time u ∈ [0, 1].
#: "min_jerk" is rest-to-rest (10u³ − 15u⁴ + 6u⁵: the first step is ≈ 0.4 % of the mean step, as
#: in a minimum-jerk retimed expert trajectory); "trapezoid" accelerates over the first and last
#: fifth of the time at a constant rate (first step ≈ 6 % of the mean, like the time-optimal
#: retiming); "linear" moves at constant speed.
PROFILES = {
    "min_jerk": lambda u: 10 * u**3 - 15 * u**4 + 6 * u**5,
    "trapezoid": lambda u: np.where(u < 0.2, u**2 / 0.32,
                                    np.where(u > 0.8, 1.0 - (1.0 - u) ** 2 / 0.32, (u - 0.1) / 0.8)),
    "linear": lambda u: u,
}


def smooth_trajectories(rng: np.random.Generator, n: int, steps: int = 50, reach: float = 0.6,
                        profile: str = "min_jerk") -> np.ndarray:
    """(n, steps, 7) float32 motions between random in-limit configurations [rad], straight in joint
    space, timed by ``profile`` (a name of :data:`PROFILES`)."""
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    margin = 0.1 * (hi - lo)
    start = rng.uniform(lo + margin, hi - margin, (n, 7))
    goal = np.clip(start + rng.uniform(-reach, reach, (n, 7)), lo + margin, hi - margin)
    blend = PROFILES[profile](np.linspace(0.0, 1.0, steps))
    return (start[:, None] + (goal - start)[:, None] * blend[None, :, None]).astype(np.float32)


def write_synthetic_dataset(
    path: str | os.PathLike,
    *,
    shards: int = 2,
    scenes_per_shard: int = 2,
    problems_per_scene: int = 4,
    splits: tuple[str, ...] = ("train",),
    seed: int = 0,
    max_cuboids: int = 12,
    max_cylinders: int = 4,
    profile: str = "min_jerk",
) -> str:
    """Write a dataset with ``shards`` shards per split, every problem accepted; the trajectories'
    time profile is ``profile`` (:data:`PROFILES`).

    Returns:
        the dataset path.
    """
    from schemas.shard import ShardData
    from schemas.synthetic import synthetic_shard
    from schemas.writer import DatasetWriter

    writer = DatasetWriter(path, job={"synthetic": True, "seed": int(seed), "by": "training.synthetic"})
    scene_index = 0
    for split in splits:
        for number in range(shards):
            base = synthetic_shard(
                seed,
                number,
                split=split,
                num_scenes=scenes_per_shard,
                problems_per_scene=problems_per_scene,
                accept_rate=1.0,
                job_seed=seed,
                first_scene_index=scene_index,
                max_cuboids=max_cuboids,
                max_cylinders=max_cylinders,
                max_volumes=0,  # random volumes would not contain the replaced targets
            )
            scene_index += scenes_per_shard
            arrays = dict(base.arrays)
            n = arrays["trajectories"].shape[0]
            rng = np.random.default_rng([seed, number, 7919])
            traj = smooth_trajectories(rng, n, profile=profile)
            arrays["trajectories"] = traj
            arrays["target_pose"] = matrix_to_pose7(eef_pose(traj[:, -1].astype(np.float64))).astype(np.float32)
            writer.write_shard(ShardData(shard_id=base.shard_id, split=split, arrays=arrays, index=base.index, info=dict(base.info)))
    writer.write_index()
    return os.fspath(path)
