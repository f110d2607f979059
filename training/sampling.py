"""Sample order of a streaming epoch: pure functions of integers and a seed.

An epoch over a split visits every (trajectory, timestep) sample exactly once:

1. **Shard order.** The split's shards are permuted with ``(seed, epoch)``
   (:func:`shard_order`) and their samples concatenated: position ``p`` of this *stream* is
   (shard, sample within the shard), where a shard's sample ``k`` is trajectory ``k // T``,
   timestep ``k % T`` (:func:`locate`).
2. **Shuffle buffer.** The stream is cut into windows of ``window`` consecutive positions and each
   window is permuted with ``(seed, epoch, window index)`` (:func:`window_permutation`). A window
   touches about ``window / (T · trajectories per shard) + 1`` shards, which is all a reader keeps
   in memory. The epoch order is ``order[i] = window start + perm[i - window start]``
   (:func:`epoch_positions`).
3. **Blocks.** After a resume offset ``offset`` (samples of this epoch already consumed), the rest
   of the order is cut into blocks of ``batch_size`` (the last may be short). Block ``g`` goes to
   rank ``g % R``; on that rank it is local step ``j = g // R``, served by DataLoader worker
   ``j % W`` (torch's DataLoader takes batches from its workers round-robin). So when every rank
   has consumed ``j`` batches, exactly the first ``j · R`` blocks are consumed: the new offset is
   a single integer (:func:`resume_offset`), and the remaining samples can be re-partitioned over
   any other world shape.

Nothing here reads files or global state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "World",
    "shard_order",
    "window_permutation",
    "epoch_positions",
    "locate",
    "num_blocks",
    "worker_blocks",
    "block_range",
    "resume_offset",
    "noise",
]

_STREAM_TAG = 0x6D70_6967  # "mpig": separates this module's seed streams from others


@dataclass(frozen=True)
class World:
    """Where one reader sits: DDP rank of ``world_size`` and DataLoader worker of ``num_workers``."""

    rank: int = 0
    world_size: int = 1
    worker: int = 0
    num_workers: int = 1

    def __post_init__(self):
        if self.world_size < 1 or not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank must be in [0, world_size), got rank={self.rank}, world_size={self.world_size}")
        if self.num_workers < 1 or not 0 <= self.worker < self.num_workers:
            raise ValueError(f"worker must be in [0, num_workers), got {self.worker} of {self.num_workers}")


def shard_order(num_shards: int, seed: int, epoch: int) -> np.ndarray:
    """Permutation of the shard indices 0..num_shards-1 for ``epoch``, (num_shards,) int64."""
    rng = np.random.default_rng([_STREAM_TAG, 1, int(seed), int(epoch)])
    return rng.permutation(int(num_shards)).astype(np.int64)


def window_permutation(length: int, seed: int, epoch: int, window_index: int) -> np.ndarray:
    """Permutation of 0..length-1 used by the shuffle window ``window_index`` of ``epoch``."""
    rng = np.random.default_rng([_STREAM_TAG, 2, int(seed), int(epoch), int(window_index)])
    return rng.permutation(int(length)).astype(np.int64)


def epoch_positions(
    order_index: np.ndarray, total: int, window: int, seed: int, epoch: int, cache: dict | None = None
) -> np.ndarray:
    """Stream positions of epoch-order indices.

    Args:
        order_index: (K,) int64 indices into the epoch order, each in [0, total).
        total: samples in the epoch.
        window: shuffle-window length in samples (≥ 1; 1 means no shuffling within shards).
        seed, epoch: the shuffle's seed and epoch.
        cache: optional dict reused across calls to keep recent window permutations.

    Returns:
        (K,) int64 stream positions (see :func:`locate`).
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    order_index = np.asarray(order_index, dtype=np.int64)
    if order_index.size and (order_index.min() < 0 or order_index.max() >= total):
        raise ValueError(f"order indices must lie in [0, {total})")
    if cache is None:
        cache = {}
    out = np.empty_like(order_index)
    wins = order_index // window
    for w in np.unique(wins):
        start = int(w) * window
        length = min(window, total - start)
        key = (int(seed), int(epoch), int(w), int(window), int(total))
        perm = cache.get(key)
        if perm is None:
            if len(cache) >= 4:
                cache.pop(next(iter(cache)))
            perm = cache[key] = window_permutation(length, seed, epoch, int(w))
        sel = wins == w
        out[sel] = start + perm[order_index[sel] - start]
    return out


def locate(positions: np.ndarray, shard_samples: np.ndarray, order: np.ndarray, timesteps: int):
    """Map stream positions to (shard index, trajectory row, timestep).

    Args:
        positions: (K,) stream positions.
        shard_samples: (S,) samples per shard (trajectories × timesteps), in manifest order.
        order: (S,) the epoch's shard order (from :func:`shard_order`).
        timesteps: samples per trajectory (T).

    Returns:
        shard (K,), row (K,), timestep (K,) int64 arrays (shard is a manifest index).
    """
    sizes = np.asarray(shard_samples, dtype=np.int64)[order]
    ends = np.cumsum(sizes)
    slot = np.searchsorted(ends, positions, side="right")
    local = positions - (ends[slot] - sizes[slot])
    return order[slot], local // timesteps, local % timesteps


def num_blocks(total: int, offset: int, batch_size: int, world_size: int, drop_last: bool) -> int:
    """Blocks left in the epoch after ``offset`` consumed samples.

    With ``drop_last`` only whole rounds of ``world_size`` full blocks are kept (every rank gets
    the same number of full batches, as DDP needs); the dropped tail differs every epoch.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    left = max(0, int(total) - int(offset))
    if drop_last:
        return (left // (batch_size * world_size)) * world_size
    return -(-left // batch_size)


def worker_blocks(world: World, blocks: int) -> np.ndarray:
    """Block indices (ascending) that ``world``'s (rank, worker) serves out of ``blocks``."""
    r, big_r, w, big_w = world.rank, world.world_size, world.worker, world.num_workers
    first = r + big_r * w
    return np.arange(first, blocks, big_r * big_w, dtype=np.int64)


def block_range(block: int, offset: int, batch_size: int, total: int) -> tuple[int, int]:
    """[start, stop) epoch-order indices of ``block``."""
    start = int(offset) + int(block) * int(batch_size)
    return start, min(start + int(batch_size), int(total))


def resume_offset(offset: int, batches_per_rank: int, batch_size: int, world_size: int, total: int) -> int:
    """Epoch offset after every rank consumed ``batches_per_rank`` batches since ``offset``."""
    return min(int(total), int(offset) + int(batches_per_rank) * int(batch_size) * int(world_size))


def _splitmix64(x: np.ndarray) -> np.ndarray:
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def noise(seed: int, problem_id: np.ndarray, timestep: np.ndarray, std: float, dof: int = 7) -> np.ndarray:
    """Gaussian joint noise that is a pure function of (seed, problem_id, timestep).

    The same sample gets the same noise in every epoch, on every rank and worker (a counter-based
    generator: SplitMix64 of the key, then Box–Muller), so its noisy configuration is stable while
    its point cloud is resampled.

    Returns:
        (K, dof) float64 noise with standard deviation ``std`` [rad].
    """
    pid = np.asarray(problem_id, dtype=np.int64).astype(np.uint64)
    ts = np.asarray(timestep, dtype=np.int64).astype(np.uint64)
    with np.errstate(over="ignore"):
        key = _splitmix64(_splitmix64(pid ^ _splitmix64(np.uint64(seed & (2**64 - 1)) + np.uint64(_STREAM_TAG))) + ts)
        j = np.arange(2 * dof, dtype=np.uint64)
        bits = _splitmix64(key[:, None] * np.uint64(0x100000001B3) + j[None, :])
    u = ((bits >> np.uint64(11)).astype(np.float64) + 0.5) / float(1 << 53)  # (0, 1)
    u1, u2 = u[:, :dof], u[:, dof:]
    return std * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
