"""Training loop of the MπNets policy: DataLoader over :class:`TrajectoryStream`, Adam, mixed
precision (float16 + GradScaler on CUDA, bfloat16 on CPU), DDP (NCCL or gloo), step-numbered
checkpoints with exact resume, per-step CSV metrics and a PNG of the curves.

The step: ``prediction = clamp(configuration + model(point_cloud, configuration), -1, 1)``, then
:func:`training.losses.policy_losses` (point matching + weighted collision hinge). Under DDP
(``torch.distributed`` initialised by the caller: ``torchrun`` or
:func:`training.distributed.launch`) every rank streams its own blocks (``drop_last`` keeps ranks
in lockstep), the logged losses are the mean over ranks, rank 0 writes metrics and checkpoints.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field

import torch

from training.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from training.losses import LossWeights, RobotPoints, policy_losses
from training.model import MotionPolicyNetwork, policy_config
from training.stream import TrajectoryStream

__all__ = ["TrainConfig", "Trainer", "train", "plot_metrics", "amp_dtype", "METRIC_FIELDS", "LR_SCHEDULES"]

METRIC_FIELDS = ("step", "epoch", "loss", "point_match", "collision", "lr", "step_time_s", "samples_per_s", "wall_s")


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs (the CLI maps its flags one-to-one onto these)."""

    # dataset root (path or fsspec URL) and its training split
    dataset: str
    split: str = "train"
    # output folder: metrics.csv, loss.png, checkpoints/, config.json
    out: str = "runs/mpinets"
    # optimiser steps to reach (a resumed run continues up to this number)
    steps: int = 1000
    # samples per step and rank
    batch_size: int = 32
    # Adam learning rate (paper: 4e-4)
    lr: float = 4e-4
    # learning-rate schedule by name (LR_SCHEDULES): "constant" (the paper's) or "cosine" (to 0 at the end
    # of the budget: `steps`, or `max_seconds` when that is set and binds first)
    lr_schedule: str = "constant"
    # registered policy size: "mpinets" (the paper's, 19 M parameters) or "tiny"
    model: str = "mpinets"
    # "auto" (cuda when available), "cpu", "cuda" or "cuda:N"
    device: str = "auto"
    # mixed precision: autocast of the network's forward pass (the losses stay float32)
    amp: bool = False
    # autocast dtype: "auto" (float16 with a GradScaler on CUDA, bfloat16 on CPU), "float16" or "bfloat16"
    amp_dtype: str = "auto"
    # DataLoader worker processes (0: build samples in the training process)
    workers: int = 0
    # seed of the stream (shuffle, noise, points) and of the weight initialisation
    seed: int = 0
    # joint noise σ of the inputs [rad]
    noise_std: float = 0.015
    # shuffle-window length of the stream [samples]
    shuffle_window: int = 1 << 16
    # loss weights and collision margin
    loss: LossWeights = field(default_factory=LossWeights)
    # robot points used by the losses
    loss_points: int = 1024
    # points per cloud: robot, obstacle, target (the paper's 2048, 4096, 128)
    cloud_points: tuple[int, int, int] = (2048, 4096, 128)
    # checkpoint every N steps (and at the end); 0: only at the end
    checkpoint_every: int = 500
    # continue from the latest checkpoint in `out`
    resume: bool = False
    # wall-clock budget [s] of one run() (None: none): training stops at the first step past it
    # (under DDP rank 0 decides and the ranks stop together); `steps` remains the upper bound
    max_seconds: float | None = None

    def __post_init__(self):
        policy_config(self.model)  # validates the name
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"unknown lr_schedule {self.lr_schedule!r}; valid: {', '.join(LR_SCHEDULES)}")
        for name in ("steps", "batch_size", "loss_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.workers < 0 or self.checkpoint_every < 0:
            raise ValueError(f"workers and checkpoint_every must be >= 0, got {self.workers}, {self.checkpoint_every}")
        if len(self.cloud_points) != 3 or min(self.cloud_points) < 1:
            raise ValueError(f"cloud_points must be three counts >= 1, got {self.cloud_points}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise ValueError(f"max_seconds must be > 0 or None, got {self.max_seconds!r}")
        if self.amp_dtype not in ("auto", "float16", "bfloat16"):
            raise ValueError(f"amp_dtype must be auto, float16 or bfloat16, got {self.amp_dtype!r}")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {self.device!r}")

    def to_json(self) -> dict:
        """Plain JSON-able dict (``loss`` as a dict, ``cloud_points`` as a list)."""
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "TrainConfig":
        """Inverse of :meth:`to_json` (unknown keys are an error)."""
        d = dict(d)
        if isinstance(d.get("loss"), dict):
            d["loss"] = LossWeights(**d["loss"])
        if "cloud_points" in d:
            d["cloud_points"] = tuple(int(v) for v in d["cloud_points"])
        return cls(**d)


#: Learning-rate factor by name: f(progress) -> multiplier of TrainConfig.lr, where progress in [0, 1]
#: is the share of the run's budget spent (:meth:`Trainer.budget_progress`: steps / ``steps``, or the
#: share of ``max_seconds`` when that is larger, so a time-capped run still decays to its end).
LR_SCHEDULES = {
    "constant": lambda progress: 1.0,
    "cosine": lambda progress: 0.5 * (1.0 + math.cos(math.pi * min(max(progress, 0.0), 1.0))),
}


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but torch sees no CUDA device")
    return dev


def amp_dtype(name: str, device: torch.device) -> torch.dtype:
    """Autocast dtype for ``TrainConfig.amp_dtype`` on ``device``: auto is float16 on CUDA, bfloat16 on CPU."""
    if name == "auto":
        return torch.float16 if device.type == "cuda" else torch.bfloat16
    return {"float16": torch.float16, "bfloat16": torch.bfloat16}[name]


def _is_dist() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


class Trainer:
    """Holds the model, optimiser, stream and loader of one run. ``run()`` trains to ``steps``."""

    def __init__(self, config: TrainConfig):
        self.config = config
        self.device = _resolve_device(config.device)
        self.rank = torch.distributed.get_rank() if _is_dist() else 0
        self.world_size = torch.distributed.get_world_size() if _is_dist() else 1
        torch.manual_seed(config.seed)
        self.model = MotionPolicyNetwork(policy_config(config.model)).to(self.device)
        self.net = self.model
        if self.world_size > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.robot_points = RobotPoints.from_sampler(config.loss_points).to(self.device)
        self.amp = bool(config.amp)
        self.amp_dtype = amp_dtype(config.amp_dtype, self.device)
        # loss scaling only for float16 (bfloat16 has float32's exponent range)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.amp and self.amp_dtype == torch.float16)
        self.stream = TrajectoryStream(
            config.dataset,
            config.split,
            batch_size=config.batch_size,
            noise_std=config.noise_std,
            shuffle_window=config.shuffle_window,
            seed=config.seed,
            drop_last=self.world_size > 1,
            num_robot_points=config.cloud_points[0],
            num_obstacle_points=config.cloud_points[1],
            num_target_points=config.cloud_points[2],
            batched=True,
        )
        if self.stream.num_samples == 0:
            raise ValueError(f"{config.dataset} has no committed {config.split!r} trajectories to train on")
        self.step = 0
        self.epoch = 0
        self.samples_seen = 0  # this rank, since the epoch (or the resumed state) started
        self.history: list[dict] = []
        # seconds spent outside training (a progress callback evaluating the model adds to it):
        # not counted against config.max_seconds
        self.paused_s = 0.0
        # share of max_seconds spent by the current run() (rank 0's clock; 0 without a time budget)
        self.time_progress = 0.0

    def budget_progress(self) -> float:
        """Share of the budget spent: max(step / steps, share of ``max_seconds`` spent) in [0, 1]."""
        return min(1.0, max(self.step / self.config.steps, self.time_progress))

    # ------------------------------------------------------------------ persistence
    def save(self) -> str:
        meta = {
            "stream": self.stream.state_dict(samples_seen=self.samples_seen),
            "config": self.config.to_json(),
            "world_size": self.world_size,
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
        }
        states = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict()}
        return save_checkpoint(self.config.out, self.step, states, meta)

    def restore(self) -> bool:
        """Load the latest checkpoint of ``out``; False when there is none."""
        if latest_checkpoint(self.config.out) is None:
            return False
        step, states, meta = load_checkpoint(self.config.out)
        self.model.load_state_dict(states["model"])
        self.optimizer.load_state_dict(states["optimizer"])
        self.stream.load_state_dict(meta["stream"])
        if self.scaler.is_enabled() and meta.get("scaler"):
            self.scaler.load_state_dict(meta["scaler"])
        self.step = step
        self.epoch = self.stream.epoch
        self.samples_seen = 0
        self.history = _read_metrics(os.path.join(self.config.out, "metrics.csv"), upto=step)
        return True

    # ------------------------------------------------------------------ loop
    def _loader(self):
        return torch.utils.data.DataLoader(
            self.stream,
            batch_size=None,  # the stream yields whole batches
            num_workers=self.config.workers,
            pin_memory=self.device.type == "cuda",
            persistent_workers=False,
        )

    def train_step(self, batch: dict) -> dict[str, float]:
        batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        self.net.train()
        with torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp):
            out = self.net(batch["point_cloud"], batch["configuration"])
        prediction = torch.clamp(batch["configuration"] + out.float(), -1.0, 1.0)
        losses = policy_losses(prediction, batch, self.robot_points, self.config.loss)
        factor = LR_SCHEDULES[self.config.lr_schedule](self.budget_progress())
        for group in self.optimizer.param_groups:
            group["lr"] = self.config.lr * factor
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(losses["loss"]).backward()  # DDP all-reduces (averages) the gradients here
        self.scaler.step(self.optimizer)  # skips the step when float16 gradients overflowed
        self.scaler.update()
        names = list(losses)
        values = torch.stack([losses[k].detach().float() for k in names])
        if self.world_size > 1:  # log the mean over ranks (the loss DDP's averaged gradient belongs to)
            torch.distributed.all_reduce(values)
            values /= self.world_size
        return dict(zip(names, values.tolist()))

    def _time_share(self, t_start: float) -> float:
        """Share of ``max_seconds`` this run() has spent (0 without a budget); under DDP rank 0's
        clock decides, so every rank uses the same learning rate and stops at the same step."""
        if self.config.max_seconds is None:
            return 0.0
        share = (time.perf_counter() - t_start - self.paused_s) / self.config.max_seconds
        if self.world_size > 1:
            flag = torch.tensor([share], device=self.device if self.device.type == "cuda" else "cpu")
            torch.distributed.broadcast(flag, src=0)
            share = float(flag.item())
        return share

    def _start_outputs(self):
        """Rank 0: create ``out``, write config.json and open metrics.csv (its writer; None elsewhere)."""
        cfg = self.config
        if self.rank != 0:
            return None
        os.makedirs(cfg.out, exist_ok=True)
        with open(os.path.join(cfg.out, "config.json"), "w") as f:
            json.dump(cfg.to_json(), f, indent=1)
        return _MetricsWriter(os.path.join(cfg.out, "metrics.csv"), self.history)

    def _train_epoch(self, writer, progress, t_start: float, wall0: float) -> tuple[bool, bool]:
        """Train on the rest of the current epoch; returns (stopped: steps or time reached, got a batch)."""
        cfg = self.config
        t_last = time.perf_counter()
        got_any = False
        for batch in self._loader():
            got_any = True
            losses = self.train_step(batch)
            n = int(batch["configuration"].shape[0])
            self.samples_seen += n
            self.step += 1
            now = time.perf_counter()
            row = {
                "step": self.step,
                "epoch": self.epoch,
                **losses,
                "lr": self.optimizer.param_groups[0]["lr"],
                "step_time_s": now - t_last,
                "samples_per_s": n * self.world_size / max(now - t_last, 1e-9),
                "wall_s": wall0 + now - t_start,
            }
            t_last = now
            self.history.append(row)
            if writer:
                writer.write(row)
            if progress is not None:
                progress(row)
            if not math.isfinite(losses["loss"]):
                raise FloatingPointError(f"loss became {losses['loss']} at step {self.step}")
            if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0 and self.step < cfg.steps:
                self._checkpoint()
            self.time_progress = self._time_share(t_start)
            if self.step >= cfg.steps or self.time_progress >= 1.0:
                return True, got_any
        return False, got_any

    def run(self, progress=None) -> dict:
        """Train until ``config.steps`` (or ``config.max_seconds``); returns a summary dict.

        Args:
            progress: optional ``progress(row)`` called after every step with the metrics row (the
                keys of :data:`METRIC_FIELDS`); it may evaluate ``self.model`` (the next step puts
                the network back in training mode). Time spent in it counts towards ``wall_s``.
        """
        cfg = self.config
        writer = self._start_outputs()
        t_start = time.perf_counter()
        self.time_progress = 0.0
        wall0 = self.history[-1]["wall_s"] if self.history else 0.0
        start_step = self.step
        stopped = self.step >= cfg.steps
        while not stopped:
            self.stream.set_epoch(self.epoch)
            stopped, got_any = self._train_epoch(writer, progress, t_start, wall0)
            if stopped:
                break
            if not got_any and self.stream.offset == 0:
                raise RuntimeError("Internal error: an epoch yielded no batch")
            self.epoch += 1
            self.samples_seen = 0
        self._checkpoint()
        if writer:
            writer.close()
        elapsed = time.perf_counter() - t_start
        done = self.step - start_step
        return {
            "steps": self.step,
            "epoch": self.epoch,
            "final_loss": self.history[-1]["loss"] if self.history else float("nan"),
            "elapsed_s": elapsed,
            "samples_per_s": done * cfg.batch_size * self.world_size / max(elapsed, 1e-9),
            "world_size": self.world_size,
            "out": cfg.out,
        }

    def _checkpoint(self) -> None:
        if self.rank == 0:
            self.save()
            plot_metrics(self.history, os.path.join(self.config.out, "loss.png"))
        if _is_dist():
            torch.distributed.barrier()


class _MetricsWriter:
    def __init__(self, path: str, history: list[dict]):
        self.f = open(path, "w", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=METRIC_FIELDS)
        self.w.writeheader()
        for row in history:
            self.w.writerow({k: row[k] for k in METRIC_FIELDS})
        self.f.flush()

    def write(self, row: dict) -> None:
        self.w.writerow({k: row[k] for k in METRIC_FIELDS})
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def _read_metrics(path: str, upto: int) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        rows = [{k: (int(v) if k in ("step", "epoch") else float(v)) for k, v in r.items()} for r in csv.DictReader(f)]
    return [r for r in rows if r["step"] <= upto]


def plot_metrics(history: list[dict], path: str) -> None:
    """PNG of the loss terms per step (log scale), raw and smoothed."""
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    steps = np.array([r["step"] for r in history])
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for key, color in (("loss", "k"), ("point_match", "tab:blue"), ("collision", "tab:red")):
        y = np.array([r[key] for r in history], dtype=float)
        if not np.any(y > 0):
            ax.plot([], [], color=color, lw=1.6, label=f"{key} (0 at every step)")
            continue
        y = np.where(y > 0, y, np.nan)
        ax.plot(steps, y, color=color, alpha=0.25, lw=0.8)
        k = max(1, len(y) // 50)
        if k > 1:
            kernel = np.ones(k) / k
            smooth = np.convolve(np.nan_to_num(y, nan=float(np.nanmin(y))), kernel, "valid")
            ax.plot(steps[k - 1 :], smooth, color=color, lw=1.6, label=f"{key} (mean of {k})")
        else:
            ax.plot(steps, y, color=color, lw=1.6, label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title("MπNets training loss")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def train(config: TrainConfig, progress=None) -> dict:
    """Build a :class:`Trainer` (resuming when asked and possible) and run it."""
    trainer = Trainer(config)
    if config.resume:
        trainer.restore()
    return trainer.run(progress=progress)
