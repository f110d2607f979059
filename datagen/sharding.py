"""The pure core of a job: which scenes exist, their split, their shard, and every rng seed.

Everything here is a function of integers (job seed, scene index) and the config, so any shard can
be regenerated alone, a resumed job redoes exactly the missing shards, and two runs of the same
config and seed agree row by row.

- split(scene)   = the first split whose cumulative fraction exceeds u(scene), with
                   u = BLAKE2b("mpigen-split-v1", scene_id) / 2**64 (uniform in [0, 1));
- shard(scene)   = `<split>-<k>`: the job's scenes of each split, in scene-index order, cut into
                   shards of scenes_per_shard scenes, except that the first shard of each split
                   holds only first_shard_scenes (when > 0: a first commit within seconds);
- expert rng     = SeedSequence([job_seed, scene_index, pair_index, EXPERT_CODES[expert]]);
- scene rng      = SeedSequence([job_seed, scene_index]) (scenes.generate.scene_rng).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.ids import scene_id
from schemas.index import SPLITS
from schemas.layout import shard_id

#: Stable integer per expert for rng derivation.
EXPERT_CODES = {"global": 1, "hybrid": 2}


def split_uniform(job_seed: int, scene_index: int) -> float:
    """u in [0, 1) from the scene id (stable on every machine)."""
    h = hashlib.blake2b(f"mpigen-split-v1\x1f{scene_id(job_seed, scene_index)}".encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little") / 2.0**64


def scene_split(job_seed: int, scene_index: int, fractions: Sequence[float]) -> str:
    """train | val | test for one scene, by `fractions` (train, val, test) summing to 1."""
    u = split_uniform(job_seed, scene_index)
    cum = 0.0
    for name, frac in zip(SPLITS, fractions):
        cum += frac
        if u < cum:
            return name
    return next(n for n, f in zip(reversed(SPLITS), reversed(list(fractions))) if f > 0)


@dataclass(frozen=True)
class ShardAssignment:
    """One shard of the job: its id, split and scene indices (ascending)."""

    shard_id: str
    split: str
    scene_indices: tuple[int, ...]


def shard_bounds(num: int, scenes_per_shard: int, first_shard_scenes: int = 0) -> list[tuple[int, int]]:
    """[lo, hi) positions of a split's `num` scenes per shard: a first shard of
    min(first_shard_scenes, scenes_per_shard) scenes when first_shard_scenes > 0, then
    scenes_per_shard each (the last one may be smaller)."""
    first = min(int(first_shard_scenes), int(scenes_per_shard)) if first_shard_scenes > 0 else int(scenes_per_shard)
    bounds, lo = [], 0
    while lo < num:
        hi = min(num, lo + (first if not bounds else int(scenes_per_shard)))
        bounds.append((lo, hi))
        lo = hi
    return bounds


def assign_shards(job_seed: int, num_scenes: int, fractions: Sequence[float], scenes_per_shard: int,
                  first_shard_scenes: int = 0) -> list[ShardAssignment]:
    """Every shard of a job, in a stable order (by first scene index); see shard_bounds."""
    by_split: dict[str, list[int]] = {s: [] for s in SPLITS}
    for i in range(int(num_scenes)):
        by_split[scene_split(job_seed, i, fractions)].append(i)
    shards = []
    for split, indices in by_split.items():
        for k, (lo, hi) in enumerate(shard_bounds(len(indices), scenes_per_shard, first_shard_scenes)):
            shards.append(ShardAssignment(shard_id(split, k), split, tuple(indices[lo:hi])))
    return sorted(shards, key=lambda p: p.scene_indices[0])


def expert_rng(job_seed: int, scene_index: int, pair_index: int, expert: str) -> np.random.Generator:
    """The rng one expert uses on one pair."""
    return np.random.default_rng(np.random.SeedSequence(
        [int(job_seed), int(scene_index), int(pair_index), EXPERT_CODES[expert]]))


def scene_mix_entry(entries: Sequence[tuple[str, str]], scene_index: int) -> tuple[str, str]:
    """(scene_type, problem_type) of a scene under the round_robin order."""
    return entries[int(scene_index) % len(entries)]


def job_shards(config) -> list[ShardAssignment]:
    """The shards of a datagen.config.JobConfig."""
    s = config.split
    return assign_shards(config.seed, config.total_scenes, (s.train, s.val, s.test), config.scenes_per_shard,
                         config.first_shard_scenes)


#: Tasks per solver actor below which scenes are split into pair ranges (the tail balance).
TASKS_PER_WORKER = 4


def pairs_per_task(num_scenes: int, pairs_per_scene: int, num_workers: int,
                   tasks_per_worker: int = TASKS_PER_WORKER) -> int:
    """Pairs of one scene a task solves: a pure function of the job's size and the worker count.

    A scene's problems are the natural task (its build is paid once), and with a warm solver per
    actor the per-task overhead is one Ray call, so a task holds a whole scene as long as there
    are at least `tasks_per_worker` x `num_workers` scenes: then the last tasks are a small share
    of every worker's time. A smaller job (a 100-problem job with 49 pairs a scene is one scene)
    splits each scene into ceil(tasks_per_worker x num_workers / num_scenes) pair ranges so every
    worker stays busy to the end; each range rebuilds the scene once per actor (the build is
    cached in the actor's solver child between tasks).

    The split never changes the dataset: the driver merges a scene's ranges in pair order.

    Returns:
        Pairs per task, in [1, pairs_per_scene].
    """
    want = max(1, int(tasks_per_worker) * int(num_workers))
    if num_scenes >= want or pairs_per_scene <= 1:
        return max(1, int(pairs_per_scene))
    chunks = min(int(pairs_per_scene), -(-want // int(num_scenes)))
    return max(1, int(pairs_per_scene) // chunks)  # floor: at least `chunks` ranges a scene


#: The tail rule: a task handed out holds at most 1 / (TAIL_SHARES x workers) of the pairs still queued.
TAIL_SHARES = 2


def tail_pairs(queued_pairs: int, num_workers: int, shares: int = TAIL_SHARES) -> int:
    """Pairs the next task may hold so that no worker idles long at the end of a job.

    Guided self-scheduling: ceil(queued_pairs / (shares x num_workers)), at least 1. While much
    work is queued this exceeds any task (big jobs are never split); as the queue drains, the last
    tasks shrink towards one pair, so the workers finish within about one pair's solve of each
    other. `shares` = 2 as each actor holds a running and a queued task (driver max_in_flight).
    The driver splits a queued task to this size (a scene's pair range in two; whole-scene tasks
    by scenes first); the split never changes the dataset (scenes merge in pair order).

    Returns:
        Pairs, >= 1.
    """
    return max(1, -(-int(queued_pairs) // max(1, int(shares) * int(num_workers))))


def work_items(scene_indices: Sequence[int], pairs_per_scene: int, pairs_per_task: int) -> list[tuple[int, int, int]]:
    """(scene_index, pair_lo, pair_hi) ranges covering every pair position of the scenes, in
    scene order then pair order (the order the driver merges them in)."""
    step = max(1, int(pairs_per_task))
    return [(int(s), lo, min(lo + step, int(pairs_per_scene))) for s in scene_indices
            for lo in range(0, max(1, int(pairs_per_scene)), step)]
