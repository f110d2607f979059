"""Synthetic shard content (random-walk trajectories, random boxes and cylinders) in the real
layout, for the writer/reader tests, the golden shard and the storage benchmark. Deterministic
in its seed. Not used by the pipeline.
"""

from __future__ import annotations

import numpy as np

from schemas.arrays import DOF, NUM_TIMESTEPS
from schemas.ids import problem_id, scene_id
from schemas.index import PROBLEM_TYPES, SCENE_TYPES, rows_to_table
from schemas.layout import shard_id as make_shard_id
from schemas.shard import ShardData


def random_walk(rng: np.random.Generator, n: int, step_rad: float = 0.02) -> np.ndarray:
    """(n, 50, 7) float32 random walks from uniform starts in [-1, 1] rad."""
    start = rng.uniform(-1.0, 1.0, (n, 1, DOF))
    steps = rng.normal(0.0, step_rad, (n, NUM_TIMESTEPS - 1, DOF))
    return np.concatenate([start, start + np.cumsum(steps, axis=1)], axis=1).astype(np.float32)


def synthetic_shard(seed: int, number: int, *, split: str = "train", num_scenes: int = 4,
                    problems_per_scene: int = 4, accept_rate: float = 0.75, job_seed: int = 0,
                    first_scene_index: int = 0, max_cuboids: int = 12, max_cylinders: int = 4,
                    max_volumes: int = 8) -> ShardData:
    """A complete, consistent ShardData with random content.

    Args:
        seed: content seed.
        number: shard number (the id is `<split>-<number>`).
        num_scenes, problems_per_scene: sizes; problems alternate experts and directions.
        accept_rate: chance a problem is accepted (stored).
        job_seed, first_scene_index: used for the ids.
        max_volumes: each scene gets 0..max_volumes random support volumes (0: the shard stores
            "no volumes"); a trajectory of a scene with volumes has a goal volume with probability
            3/4 and then every other volume of its scene as negative volumes (the layout of the
            real cubby / dresser scenes). Synthetic volumes need not contain the targets. Drawn
            from their own generator, so the other arrays do not depend on max_volumes.
    """
    rng = np.random.default_rng([seed, number])
    sid = make_shard_id(split, number)
    scene_indices = first_scene_index + np.arange(num_scenes)
    arrays = _scene_arrays(rng, job_seed, scene_indices, max_cuboids, max_cylinders)
    rows, pids, scene_rows, targets = _problems(rng, arrays["scene_id"], scene_indices, problems_per_scene,
                                                accept_rate, job_seed, split, sid)
    n = len(pids)
    arrays["trajectories"] = random_walk(rng, n)
    arrays["problem_id"] = np.array(pids, dtype=np.int64)
    arrays["scene_row"] = np.array(scene_rows, dtype=np.int32)
    arrays["target_pose"] = np.array(targets, dtype=np.float32).reshape(n, 7)
    arrays.update(_synthetic_volumes(np.random.default_rng([seed, number, 1]), arrays["scene_row"], num_scenes,
                                     max_volumes))
    info = {"synthetic_seed": seed,
            "scene_indices": [int(scene_indices[0]), int(scene_indices[-1]) + 1] if num_scenes else []}
    return ShardData(shard_id=sid, split=split, arrays=arrays, index=rows_to_table(rows), info=info)


def _quats(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniformly random unit quaternions (w, x, y, z), shape (*shape, 4)."""
    q = rng.normal(size=(*shape, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _scene_arrays(rng: np.random.Generator, job_seed: int, scene_indices: np.ndarray, max_cuboids: int,
                  max_cylinders: int) -> dict[str, np.ndarray]:
    """The obstacle and id arrays of the scenes: 1..max_cuboids boxes and 0..max_cylinders
    cylinders each, padded to the largest counts (at least 1) with zero-size rows."""
    s = len(scene_indices)
    ncub = rng.integers(1, max_cuboids + 1, s)
    ncyl = rng.integers(0, max_cylinders + 1, s)
    c, y = max(1, int(ncub.max(initial=1))), max(1, int(ncyl.max(initial=1)))
    cub_mask = (np.arange(c)[None, :] < ncub[:, None])
    cyl_mask = (np.arange(y)[None, :] < ncyl[:, None])
    return {
        "scene_id": np.array([scene_id(job_seed, i) for i in scene_indices], dtype=np.int64),
        "scene_index": scene_indices.astype(np.int64),
        "num_cuboids": ncub.astype(np.int32), "num_cylinders": ncyl.astype(np.int32),
        "cuboid_centers": rng.uniform(-1, 1, (s, c, 3)) * cub_mask[..., None],
        "cuboid_dims": rng.uniform(0.02, 0.6, (s, c, 3)) * cub_mask[..., None],
        "cuboid_quats": np.where(cub_mask[..., None], _quats(rng, (s, c)), [1.0, 0, 0, 0]),
        "cylinder_centers": rng.uniform(-1, 1, (s, y, 3)) * cyl_mask[..., None],
        "cylinder_radii": rng.uniform(0.02, 0.15, (s, y)) * cyl_mask,
        "cylinder_heights": rng.uniform(0.05, 0.35, (s, y)) * cyl_mask,
        "cylinder_quats": np.where(cyl_mask[..., None], _quats(rng, (s, y)), [1.0, 0, 0, 0]),
    }


def _problems(rng: np.random.Generator, scene_ids: np.ndarray, scene_indices: np.ndarray, problems_per_scene: int,
              accept_rate: float, job_seed: int, split: str, sid: str) -> tuple[list, list, list, list]:
    """Index rows of every problem (experts and directions alternating) and, per accepted one,
    its problem id, scene row and random target pose."""
    rows, pids, scene_rows, targets = [], [], [], []
    for srow, si in enumerate(scene_indices):
        for k in range(problems_per_scene):
            expert, direction, pair = ("global", "hybrid")[k % 2], ("forward", "backward")[(k // 2) % 2], k // 4
            pid = problem_id(job_seed, int(si), pair, direction, expert)
            accepted = bool(rng.random() < accept_rate)
            codes = [] if accepted else [str(rng.choice(["env_collision", "no_plan", "timeout", "miss_position"]))]
            row = len(pids) if accepted else -1
            if accepted:
                pids.append(pid)
                scene_rows.append(srow)
                targets.append(np.concatenate([rng.uniform(-0.8, 0.8, 3), _quats(rng, ())]))
            rows.append({
                "problem_id": pid, "scene_id": int(scene_ids[srow]), "scene_index": int(si), "pair_index": pair,
                "scene_type": SCENE_TYPES[int(si) % len(SCENE_TYPES)], "problem_type": PROBLEM_TYPES[int(si) % 2],
                "expert": expert, "direction": direction, "split": split, "accepted": accepted, "error_codes": codes,
                "shard": sid, "row": row, "scene_row": srow, "seed": job_seed,
                "plan_time_s": float(rng.uniform(0.5, 20)), "total_time_s": float(rng.uniform(1, 30)),
                "ee_path_length_m": float(rng.uniform(0.2, 2.0)), "ee_rotation_deg": float(rng.uniform(0, 180)),
                "sparc_joint": float(rng.uniform(-3, -1)), "sparc_ee": float(rng.uniform(-3, -1)),
                "final_position_error_m": float(rng.exponential(0.01)),
                "final_rotation_error_deg": float(rng.exponential(5.0)), "max_jerk": float(rng.uniform(0, 0.2)),
            })
    return rows, pids, scene_rows, targets


def _synthetic_volumes(rng: np.random.Generator, scene_row: np.ndarray, num_scenes: int,
                       max_volumes: int) -> dict[str, np.ndarray]:
    """Random support volumes per scene and goal / negative volumes per trajectory."""
    nvol = rng.integers(0, max_volumes + 1, num_scenes) if max_volumes > 0 else np.zeros(num_scenes, np.int64)
    v = max(1, int(nvol.max(initial=0)))
    mask = np.arange(v)[None, :] < nvol[:, None]
    q = rng.normal(size=(num_scenes, v, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    n = len(scene_row)
    real = nvol[scene_row] if n else np.zeros(0, np.int64)
    has = (real > 0) & (rng.random(n) < 0.75)
    goal = np.where(has, np.floor(rng.random(n) * np.maximum(real, 1)).astype(np.int64), -1)
    negative = (np.arange(v)[None, :] < real[:, None]) & has[:, None] & (np.arange(v)[None, :] != goal[:, None])
    return {
        "goal_volume": goal.astype(np.int32),
        "negative_volumes": negative,
        "num_volumes": nvol.astype(np.int32),
        "volume_centers": (rng.uniform(-0.8, 0.8, (num_scenes, v, 3)) * mask[..., None]).astype(np.float32),
        "volume_dims": (rng.uniform(0.1, 0.5, (num_scenes, v, 3)) * mask[..., None]).astype(np.float32),
        "volume_quats": np.where(mask[..., None], q, [1.0, 0, 0, 0]).astype(np.float32),
    }
