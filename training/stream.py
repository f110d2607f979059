"""``TrajectoryStream``: a torch IterableDataset over a split's committed shards.

The sample order (shard order, shuffle window, rank and worker blocks, resume offset) is the pure
arithmetic of :mod:`training.sampling`; this module reads rank and worker, loads shards as the
order reaches them, and builds whole chunks of samples at once (noise, FK, point clouds) with
:class:`training.pointcloud.PointCloudSampler`.

Usage::

    stream = TrajectoryStream("data/demo", "train", batch_size=64, seed=0)
    loader = torch.utils.data.DataLoader(stream, batch_size=64, num_workers=4)
    for epoch in range(k):
        stream.set_epoch(epoch)
        for step, batch in enumerate(loader): ...
        # mid-epoch: state = stream.state_dict(samples_seen=(step + 1) * 64)

Give the DataLoader the same ``batch_size`` as the stream: the stream lays its blocks out so that
the batches torch takes round-robin from its workers are exactly the blocks of the epoch order.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from robot.constants import REAL_JOINT_LIMITS
from robot.primitives import ARRAY_NAMES
from robot.kinematics import fk
from robot.transforms import pose7_to_matrix
from schemas.index import job_finger_width
from training import sampling
from training.pointcloud import FaceTable, PointCloudSampler, gripper_pool, robot_link_pool

__all__ = ["TrajectoryStream", "ShardSamples", "normalize_np", "unnormalize_np", "PRIMITIVE_KEYS"]

#: Keys of the padded primitive tensors in every item: the dataset contract's obstacle arrays.
PRIMITIVE_KEYS = ARRAY_NAMES

_LO = REAL_JOINT_LIMITS[:, 0]
_HI = REAL_JOINT_LIMITS[:, 1]


def normalize_np(q: np.ndarray) -> np.ndarray:
    """Joint positions [rad] (..., 7) -> [-1, 1] over the real limits."""
    return 2.0 * (q - _LO) / (_HI - _LO) - 1.0


def unnormalize_np(x: np.ndarray) -> np.ndarray:
    """[-1, 1] (..., 7) -> joint positions [rad] over the real limits."""
    return (np.asarray(x, np.float64) + 1.0) * 0.5 * (_HI - _LO) + _LO


@dataclass(frozen=True)
class ShardSamples:
    """What a reader keeps of one shard (all small): arrays plus the derived face table.

    trajectories (n, T, 7) float32, problem_id (n,), scene_row (n,), target_frames (n, 4, 4),
    primitives: name -> (s, C, ...) padded to the stream's (C, Y), faces: FaceTable over s scenes.
    """

    trajectories: np.ndarray
    problem_id: np.ndarray
    scene_row: np.ndarray
    target_pose: np.ndarray
    target_frames: np.ndarray
    primitives: dict
    faces: FaceTable


def _pad(a: np.ndarray, size: int, fill: float = 0.0) -> np.ndarray:
    if a.shape[1] == size:
        return a
    pad = np.full((a.shape[0], size - a.shape[1], *a.shape[2:]), fill, a.dtype)
    return np.concatenate([a, pad], axis=1)


_ALIGN = 64  # byte alignment of each key's region in a packed batch


def _layout(like: dict, n: int) -> tuple[list, int]:
    """[(key, byte offset, dtype name, row shape)] of ``n`` rows of every key of ``like``, and the bytes."""
    spec, total = [], 0
    for k, v in like.items():
        spec.append((k, total, str(v.dtype).replace("torch.", ""), tuple(v.shape[1:])))
        total += -(-n * v[0].numel() * v.element_size() // _ALIGN) * _ALIGN
    return spec, max(total, 1)


def _views(buf: torch.Tensor, base: int, spec: list, n: int) -> dict:
    """(n, ...) tensors over ``buf`` at the offsets of ``spec`` (relative to ``base``)."""
    out = {}
    for k, off, dtype, row in spec:
        dt = getattr(torch, dtype)
        count = n * int(np.prod(row, dtype=np.int64)) * torch.empty(0, dtype=dt).element_size()
        out[k] = buf[base + off : base + off + count].view(dt).view(n, *row)
    return out


def _packed_empty(like: dict, n: int, shared: bool) -> dict:
    """Uninitialised (n, ...) tensors shaped and typed as ``like``'s rows, all views of one storage
    (one shared-memory segment per batch when ``shared``, instead of one per key)."""
    spec, total = _layout(like, n)
    if shared:  # allocated in shared memory directly (share_memory_() would allocate, then copy)
        buf = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(total))
    else:
        buf = torch.empty(total, dtype=torch.uint8)
    return _views(buf, 0, spec, n)


class _SlotPool:
    """Reusable shared-memory batch slots of one DataLoader worker.

    A fresh shared segment per batch costs the worker ~5 ms of kernel page supply per 6.4 MB batch
    and the main process as much again to map it (bench/loader.py). Instead a worker writes a batch
    into a free slot of one segment and sends a :class:`_SlotBatch`; unpickling it in the main
    process copies the batch into ordinary memory and marks the slot free (an int32 flag in the
    segment's header). The consumer never sees slot memory, so a slot can be reused whatever it
    does with the batch. When no slot is free the worker falls back to a one-off segment.
    """

    HEADER = 64

    def __init__(self, like: dict, batch_size: int, slots: int = 4):
        self.spec, self.slot_bytes = _layout(like, batch_size)
        self.slot_bytes = -(-self.slot_bytes // _ALIGN) * _ALIGN
        self.batch_size = batch_size
        self.slots = slots
        total = self.HEADER + slots * self.slot_bytes
        self.buf = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(total))
        self.flags = self.buf[: 4 * slots].view(torch.int32)
        self.flags.zero_()
        self.next = 0

    def fits(self, like: dict) -> bool:
        return [(k, d, r) for k, _, d, r in self.spec] == [(k, d, r) for k, _, d, r in _layout(like, 1)[0]]

    def acquire(self) -> int | None:
        """A free slot, now marked busy, or None."""
        for _ in range(self.slots):
            slot, self.next = self.next, (self.next + 1) % self.slots
            if int(self.flags[slot]) == 0:
                self.flags[slot] = 1
                return slot
        return None

    def views(self, slot: int, n: int) -> dict:
        return _views(self.buf, self.HEADER + slot * self.slot_bytes, self.spec, n)


class _SlotBatch:
    """What a worker sends for a batch in a pool slot; the main process unpickles it as a dict."""

    __slots__ = ("pool", "slot", "n")

    def __init__(self, pool: _SlotPool, slot: int, n: int):
        self.pool, self.slot, self.n = pool, slot, n

    def __reduce__(self):
        p = self.pool
        return (_unpack_slot, (p.buf, p.HEADER + self.slot * p.slot_bytes, self.slot, p.spec, self.n))


class _Batch(dict):
    """A batch copied out of a worker's slot pool; keeps the pool mapped for the next batches."""

    __slots__ = ("_pool",)


def _unpack_slot(buf: torch.Tensor, base: int, slot: int, spec: list, n: int) -> dict:
    src = _views(buf, base, spec, n)
    dst_spec, total = _layout(src, n)
    dst = _views(torch.empty(total, dtype=torch.uint8), 0, dst_spec, n)
    for k, v in src.items():
        dst[k].copy_(v)
    buf[: _SlotPool.HEADER].view(torch.int32)[slot] = 0  # copied: the worker may reuse the slot
    out = _Batch(dst)
    out._pool = buf
    return out


def _check_arguments(split, batch_size, chunk, shuffle_window, max_cached_shards, noise_std, target_points,
                     rank, world_size) -> None:
    """ValueError (naming the valid choices) for arguments of :class:`TrajectoryStream` out of range."""
    from schemas.index import SPLITS
    from training.pointcloud import TARGET_POINTS

    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if batch_size < 1 or chunk < 1 or shuffle_window < 1 or max_cached_shards < 1:
        raise ValueError(
            f"batch_size, chunk, shuffle_window and max_cached_shards must be >= 1, got "
            f"{batch_size}, {chunk}, {shuffle_window}, {max_cached_shards}"
        )
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0 [rad], got {noise_std}")
    if target_points not in TARGET_POINTS:
        raise ValueError(f"target_points must be one of {', '.join(TARGET_POINTS)}, got {target_points!r}")
    if (rank is None) != (world_size is None):
        raise ValueError("give both rank and world_size, or neither")
    if world_size is not None:
        sampling.World(rank=rank, world_size=world_size)  # validates


class TrajectoryStream(IterableDataset):
    """Streams (trajectory, timestep) samples of one split with a fresh point cloud per item.

    Args:
        path_or_url: dataset root (directory or fsspec URL).
        split: train | val | test.
        batch_size: the DataLoader's batch size (per rank); blocks of the epoch order have this size.
        noise_std: σ of the Gaussian joint noise [rad] (a pure function of seed, problem, timestep).
        shuffle_window: shuffle-buffer length in samples (1: no shuffling within the stream).
        seed: seed of the shuffle, the noise and the points.
        rank, world_size: DDP position; default from torch.distributed when initialised, else 0 / 1.
        drop_last: keep only whole rounds of ``world_size`` full batches per epoch (DDP lockstep).
        chunk: samples generated together inside a worker (vectorisation width).
        num_robot_points, num_obstacle_points, num_target_points: cloud layout (2048/4096/128).
        obstacle_allocation: how the obstacle points are shared among primitives, one of
            training.pointcloud.OBSTACLE_ALLOCATIONS: "reference" (default: int(area share × 4096)
            + 500 per primitive, then 4096 from their union) or "area" (area-weighted).
        target_points: where the target points sit, one of training.pointcloud.TARGET_POINTS:
            "final" (default, as the reference: the gripper at FK of the trajectory's final
            configuration) or "target" (the stored target pose).
        storage_options: fsspec options.
        max_cached_shards: shards kept in memory per worker.
        batched: yield whole batches (one per block of ``batch_size``, dict of (b, …) tensors) instead
            of items; use it with ``DataLoader(stream, batch_size=None)``. Same samples, no
            per-item collation; in DataLoader workers the batches are built in shared memory,
            in-process a batch is a view of its chunk's rows (no copy; it keeps the chunk alive).

    Each item is a dict of tensors: ``point_cloud`` (N, 4) float32, ``configuration`` (7,) and
    ``supervision`` (7,) float32 in [-1, 1], ``target_pose`` (7,), the padded primitive tensors
    (:data:`PRIMITIVE_KEYS`, (C, …) and (Y, …)), ``problem_id`` and ``timestep`` int64 scalars.
    """

    def __init__(
        self,
        path_or_url: str | os.PathLike,
        split: str = "train",
        *,
        batch_size: int = 1,
        noise_std: float = 0.015,
        shuffle_window: int = 1 << 16,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
        drop_last: bool = False,
        chunk: int = 256,
        num_robot_points: int = 2048,
        num_obstacle_points: int = 4096,
        num_target_points: int = 128,
        obstacle_allocation: str = "reference",
        target_points: str = "final",
        storage_options: dict | None = None,
        max_cached_shards: int = 4,
        batched: bool = False,
    ):
        _check_arguments(split, batch_size, chunk, shuffle_window, max_cached_shards, noise_std, target_points,
                         rank, world_size)
        self.target_points = target_points
        self.url = os.fspath(path_or_url)
        self.split = split
        self.batch_size = int(batch_size)
        self.noise_std = float(noise_std)
        self.shuffle_window = int(shuffle_window)
        self.seed = int(seed)
        self.drop_last = bool(drop_last)
        self.chunk = int(chunk)
        self.storage_options = dict(storage_options or {})
        self.max_cached_shards = int(max_cached_shards)
        self.batched = bool(batched)
        self._rank, self._world_size = rank, world_size
        self._open_split()
        # the robot and target points with the dataset's finger opening (0.025 when it records none)
        self.finger_width = job_finger_width(self._dataset.job)
        self.sampler = PointCloudSampler(
            num_robot_points,
            num_obstacle_points,
            num_target_points,
            robot_pool=robot_link_pool(),
            target_pool=gripper_pool(finger_width=self.finger_width),
            obstacle_allocation=obstacle_allocation,
            finger_width=self.finger_width,
        )
        self.epoch = 0
        self.offset = 0
        self._start_offset = 0
        self._yielded = 0
        self._cache: OrderedDict[int, ShardSamples] = OrderedDict()
        self._perm_cache: dict = {}

    def _open_split(self) -> None:
        """Open the dataset and read the split's shard list, sizes and primitive paddings."""
        from schemas.arrays import NUM_TIMESTEPS
        from schemas.reader import open_dataset

        self._dataset = open_dataset(self.url, self.storage_options)
        self._entries = self._dataset.shards(self.split)
        self.timesteps = NUM_TIMESTEPS
        self.shard_trajectories = np.array([e.num_trajectories for e in self._entries], dtype=np.int64)
        self.num_samples = int(self.shard_trajectories.sum()) * self.timesteps
        self.num_cuboids = max([e.arrays["cuboid_centers"].shape[1] for e in self._entries] or [1])
        self.num_cylinders = max([e.arrays["cylinder_centers"].shape[1] for e in self._entries] or [1])

    # ------------------------------------------------------------------ world and order
    def world(self) -> sampling.World:
        """The (rank, world size, worker, workers) of the calling process."""
        rank, world_size = self._rank, self._world_size
        if rank is None:
            if torch.distributed.is_available() and torch.distributed.is_initialized():
                rank, world_size = torch.distributed.get_rank(), torch.distributed.get_world_size()
            else:
                rank, world_size = 0, 1
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        return sampling.World(rank=rank, world_size=world_size, worker=worker, num_workers=workers)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch (the shuffle and the points follow it). A new epoch starts at offset 0;
        setting the epoch a resumed state is in keeps its offset."""
        if int(epoch) != self.epoch:
            self.epoch = int(epoch)
            self.offset = 0
        self._start_offset = self.offset
        self._yielded = 0

    def blocks(self) -> int:
        """Blocks (batches over all ranks) left in this epoch."""
        world = self.world()
        return sampling.num_blocks(self.num_samples, self.offset, self.batch_size, world.world_size, self.drop_last)

    def __len__(self) -> int:
        """Samples this rank yields in the rest of this epoch (over all its workers)."""
        world = self.world()
        nblocks = self.blocks()
        mine = np.arange(world.rank, nblocks, world.world_size)
        if not mine.size:
            return 0
        last = sampling.block_range(int(mine[-1]), self.offset, self.batch_size, self.num_samples)
        return (mine.size - 1) * self.batch_size + (last[1] - last[0])

    # ------------------------------------------------------------------ resume
    def state_dict(self, samples_seen: int | None = None) -> dict:
        """Where the epoch stands, as plain integers (JSON-safe).

        Args:
            samples_seen: samples this rank consumed since the epoch started (or since the state
                was loaded). Needed with DataLoader workers (the main process does not see them);
                without workers, the items this object yielded are counted.

        Returns:
            {"epoch", "offset", "seed", "num_samples"}: ``offset`` samples of ``epoch`` are done.
        """
        seen = self._yielded if samples_seen is None else int(samples_seen)
        if seen < 0:
            raise ValueError(f"samples_seen must be >= 0, got {seen}")
        world = self.world()
        batches = -(-seen // self.batch_size)  # a short batch only ends a rank's epoch
        offset = sampling.resume_offset(
            self._start_offset, batches, self.batch_size, world.world_size, self.num_samples
        )
        epoch = self.epoch
        left = sampling.num_blocks(self.num_samples, offset, self.batch_size, world.world_size, self.drop_last)
        if left == 0:
            epoch, offset = epoch + 1, 0
        return {"epoch": int(epoch), "offset": int(offset), "seed": self.seed, "num_samples": self.num_samples}

    def load_state_dict(self, state: dict) -> None:
        """Resume at ``state`` (from :meth:`state_dict`, possibly saved under another world shape).

        Raises:
            ValueError: the state belongs to another dataset size.
        """
        if int(state["num_samples"]) != self.num_samples:
            raise ValueError(
                f"state is for a split of {state['num_samples']} samples, this one has {self.num_samples}"
            )
        self.seed = int(state["seed"])
        self.epoch = int(state["epoch"])
        self.offset = int(state["offset"])
        self._start_offset = self.offset
        self._yielded = 0

    # ------------------------------------------------------------------ data
    def _target_frames(self, traj: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
        """T_right_gripper_in_base (n, 4, 4) of the target points: FK of each trajectory's final
        configuration ("final") or the stored target pose ("target")."""
        if not len(target_pose):
            return np.zeros((0, 4, 4))
        if self.target_points == "final":
            from training.pointcloud import right_gripper_frames

            return right_gripper_frames(np.asarray(traj[:, -1], dtype=np.float64))
        return pose7_to_matrix(target_pose.astype(np.float64))

    def _shard(self, index: int) -> ShardSamples:
        got = self._cache.get(index)
        if got is not None:
            self._cache.move_to_end(index)
            return got
        shard = self._dataset.open_shard(self._entries[index])
        traj = shard.read("trajectories")
        prims = {k: shard.read(k) for k in PRIMITIVE_KEYS}
        c, y = self.num_cuboids, self.num_cylinders
        for k in ("cuboid_centers", "cuboid_dims"):
            prims[k] = _pad(prims[k], c)
        prims["cuboid_quats"] = _pad(prims["cuboid_quats"], c)
        for k in ("cylinder_centers", "cylinder_radii", "cylinder_heights", "cylinder_quats"):
            prims[k] = _pad(prims[k], y)
        for k in ("cuboid_quats", "cylinder_quats"):  # identity for padding rows
            q = prims[k]
            prims[k] = np.where(np.linalg.norm(q, axis=-1, keepdims=True) > 0, q, np.array([1, 0, 0, 0], q.dtype))
        target_pose = shard.read("target_pose")
        got = ShardSamples(
            trajectories=traj,
            problem_id=shard.read("problem_id").astype(np.int64),
            scene_row=shard.read("scene_row").astype(np.int64),
            target_pose=target_pose,
            target_frames=self._target_frames(traj, target_pose),
            primitives={k: v.astype(np.float32) for k, v in prims.items()},
            faces=FaceTable.from_arrays(*(prims[k] for k in PRIMITIVE_KEYS)),
        )
        self._cache[index] = got
        while len(self._cache) > self.max_cached_shards:
            self._cache.popitem(last=False)
        return got

    def build(self, shard: np.ndarray, row: np.ndarray, t: np.ndarray, rng: np.random.Generator) -> dict:
        """Build a chunk of K samples as batched numpy arrays, in the order given.

        Args:
            shard, row, t: (K,) manifest shard index, trajectory row, timestep of each sample.
            rng: generator for the points.

        Returns:
            dict of arrays with a leading K axis (the item keys).
        """
        return self._build(shard, row, t, rng)

    def _build(self, shard, row, t, rng) -> dict:
        """Build K samples shard by shard (one sampler call per shard, in shard order), each
        written straight to its row of the given order (no permutation afterwards).

        Returns:
            dict of (K, ...) arrays, row i = sample i of (shard, row, t).
        """
        order = np.argsort(shard, kind="stable")  # grouped position g holds sample order[g]
        shard, row, t = shard[order], row[order], t[order]
        k = shard.shape[0]
        out = {
            "configuration": np.empty((k, 7), np.float32),
            "supervision": np.empty((k, 7), np.float32),
            "target_pose": np.empty((k, 7), np.float32),
            "problem_id": np.empty(k, np.int64),
            "timestep": np.empty(k, np.int64),
            "point_cloud": np.empty((k, self.sampler.num_points, 4), np.float32),
        }
        last = self.timesteps - 1
        bounds = np.flatnonzero(np.diff(shard)) + 1
        for lo, hi in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [k]])):
            data = self._shard(int(shard[lo]))
            r, ts, dest = row[lo:hi], t[lo:hi], order[lo:hi]
            q = data.trajectories[r, ts].astype(np.float64)
            q_next = data.trajectories[r, np.minimum(ts + 1, last)].astype(np.float64)
            pid = data.problem_id[r]
            noisy = np.clip(q + sampling.noise(self.seed, pid, ts, self.noise_std), _LO, _HI)
            out["configuration"][dest] = normalize_np(noisy)
            out["supervision"][dest] = normalize_np(q_next)
            out["target_pose"][dest] = data.target_pose[r]
            out["problem_id"][dest] = pid
            out["timestep"][dest] = ts
            scene = data.scene_row[r]
            self.sampler.sample(noisy, data.target_frames[r], data.faces, scene, rng, out=out["point_cloud"], rows=dest)
            for name in PRIMITIVE_KEYS:
                v = data.primitives[name]
                if name not in out:
                    out[name] = np.empty((k, *v.shape[1:]), np.float32)
                out[name][dest] = v[scene]
        return out

    def _chunks(self, world: sampling.World):
        """(blocks, epoch-order indices) chunks this (rank, worker) serves, in order."""
        nblocks = sampling.num_blocks(self.num_samples, self.offset, self.batch_size, world.world_size, self.drop_last)
        mine = sampling.worker_blocks(world, nblocks)
        per_chunk = max(1, self.chunk // self.batch_size)
        for i in range(0, mine.size, per_chunk):
            group = mine[i : i + per_chunk]
            ranges = [sampling.block_range(int(g), self.offset, self.batch_size, self.num_samples) for g in group]
            idx = np.concatenate([np.arange(a, b, dtype=np.int64) for a, b in ranges])
            yield group, idx

    def __iter__(self):
        world = self.world()
        in_worker = get_worker_info() is not None
        pool = None  # this worker's reusable shared batch slots (batched mode)
        order = sampling.shard_order(len(self._entries), self.seed, self.epoch)
        for group, idx in self._chunks(world):
            pos = sampling.epoch_positions(
                idx, self.num_samples, self.shuffle_window, self.seed, self.epoch, self._perm_cache
            )
            shard, row, t = sampling.locate(pos, self.shard_trajectories * self.timesteps, order, self.timesteps)
            rng = np.random.default_rng([0x706F696E, self.seed, self.epoch, self.offset, int(group[0])])
            tensors = {k: torch.from_numpy(v) for k, v in self._build(shard, row, t, rng).items()}  # epoch order
            if not self.batched:
                for j in range(idx.size):
                    self._yielded += 1
                    yield {k: v[j] for k, v in tensors.items()}
                continue
            if in_worker and (pool is None or not pool.fits(tensors)):
                pool = _SlotPool(tensors, self.batch_size)
            for lo in range(0, idx.size, self.batch_size):
                n = min(self.batch_size, idx.size - lo)
                self._yielded += n
                if not in_worker:  # in-process: the batch is a view of the chunk's rows (no copy)
                    yield {k: v[lo : lo + n] for k, v in tensors.items()}
                    continue
                slot = pool.acquire()
                batch = _packed_empty(tensors, n, shared=True) if slot is None else pool.views(slot, n)
                for k, v in tensors.items():
                    batch[k].copy_(v[lo : lo + n])
                yield batch if slot is None else _SlotBatch(pool, slot, n)
