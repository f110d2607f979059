"""Learning outcome: train the MπNets policy on generated data, roll it out on held-out problems.

Given a dataset (``--data PATH``), or the size's job config + ``--seed`` to generate one with
``mpigen generate`` through the real pipeline (Ray on 127.0.0.1, OMPL, verification, Zarr + Parquet),
this trains the policy through :class:`training.TrajectoryStream` for the size's budget (steps, or
minutes with ``--minutes``), rolls it out closed-loop on the dataset's **test split** (held-out
scenes) with :func:`training.rollout.evaluate_split` (batched rollouts, judged by
``experts.verify.verify``: success is the experts' own acceptance), and prints the paper's Table 1
columns for the trained policy, for the same network at its initial weights (untrained) and for the
experts' stored trajectories on the same problems, plus a "stand still" reference (the start
configuration kept: what a policy that only learned not to move would score). It also evaluates a
subset at a few steps during training and writes OUT/learn.png (loss curves; success and median position error over
the steps), OUT/result.json, and one JSON line last on stdout.

    python bench/learn.py --size smoke                    # CPU, tabletop, tiny model (docs/training.md)
    python bench/learn.py --size cpu                      # the paper mix, tiny model, <= 90 min
    python bench/learn.py --size gpu                      # the paper model on one GPU, <= 8 min in all
    python bench/learn.py --size smoke --data data/ds     # an existing dataset (its test split)
    python bench/learn.py --size smoke --compare A B      # same budget and seed on two datasets

With ``--compare A B`` both policies are evaluated on the test split of ``--eval-data`` (default A),
so datasets generated from one job config and seed (e.g. two retiming options) are judged on the
very same held-out problems; the side-by-side table and a JSON line ``{"compare": [...]}`` follow.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

# bench/robot.py would shadow the `robot` package: drop this folder from the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

#: Summary keys of one policy reported in the JSON line (trained; the untrained under ``untrained_``).
POLICY_KEYS = ("success_pct", "env_collision_pct", "self_collision_pct", "joint_limit_pct",
               "position_error_cm_median", "orientation_error_deg_median", "within_1cm_pct",
               "within_15deg_pct", "smooth_pct", "mean_steps", "time_per_step_s")


@dataclass(frozen=True)
class LearnSize:
    """One benchmark size: the job that generates its data, the training budget and the evaluation."""

    # what the size is for (printed and documented)
    description: str
    # registered policy size (training.model.POLICY_CONFIGS)
    model: str
    # optimiser steps (the budget unless `minutes` is set; then the upper bound)
    steps: int
    batch_size: int
    lr: float
    lr_schedule: str = "constant"
    # σ of the training inputs' joint noise [rad] (the paper's 0.015)
    noise_std: float = 0.015
    # wall-clock training budget [min] (None: `steps` decides)
    minutes: float | None = None
    # "cpu" | "auto" (cuda when available)
    device: str = "cpu"
    amp: bool = False
    # DataLoader workers (None: min(8, cores - 2) on CUDA, 0 on CPU)
    workers: int | None = 0
    # torch intra-op threads on CPU (None: torch's default)
    threads: int | None = 1
    # test problems evaluated at the end (None: the whole test split)
    eval_limit: int | None = None
    # test problems evaluated at each intermediate checkpoint
    curve_limit: int = 32
    # intermediate evaluations (evenly spaced over the budget; step 0 and the end come on top)
    curve_points: int = 3
    # rollout step limit (the paper's 150)
    max_steps: int = 150
    # points per cloud (robot, obstacle, target) in training and rollouts (the paper's 2048, 4096, 128)
    cloud_points: tuple[int, int, int] = (2048, 4096, 128)
    # problems per batched rollout
    rollout_batch: int = 128
    # seconds the stream is timed alone (one process) on CUDA or with DataLoader workers
    loader_seconds: float = 6.0
    # the generating job (a datagen.config.JobConfig mapping; --seed and the output are set here)
    job: dict = field(default_factory=dict)

    def __post_init__(self):
        from training.model import policy_config

        policy_config(self.model)
        if self.steps < 1 or self.batch_size < 1 or self.curve_limit < 1 or self.curve_points < 0:
            raise ValueError(f"steps, batch_size, curve_limit must be >= 1 and curve_points >= 0, got {self}")
        if not self.noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0 [rad], got {self.noise_std!r}")
        if self.minutes is not None and not self.minutes > 0:
            raise ValueError(f"minutes must be > 0 or None, got {self.minutes!r}")


def _tabletop_job(num_scenes: int, max_pairs: int, experts: str = "both", test: float = 0.25) -> dict:
    return {"num_scenes": num_scenes, "num_problems": None, "experts": experts, "scenes_per_shard": 4,
            "problem_timeout_s": 60.0,
            "scenes": {"mix": {"tabletop/neutral": 0.5, "tabletop/task": 0.5}, "order": "round_robin",
                       "candidates_per_set": 3, "max_pairs": max_pairs},
            "split": {"train": 1.0 - test, "val": 0.0, "test": test}, "ray": {"include_dashboard": False}}


def _paper_mix_job(num_scenes: int, max_pairs: int, shard: int) -> dict:
    return {"num_scenes": num_scenes, "num_problems": None, "experts": "both", "scenes_per_shard": shard,
            "problem_timeout_s": 60.0,
            "scenes": {"order": "round_robin", "candidates_per_set": 3, "max_pairs": max_pairs},
            "split": {"train": 0.85, "val": 0.0, "test": 0.15}, "ray": {"include_dashboard": False}}


#: The sizes by name (docs/training.md, "Learning-outcome benchmark").
SIZES: dict[str, LearnSize] = {
    "tiny": LearnSize(
        description="test size: 4 steps on a 4-scene tabletop job, 8-step rollouts (seconds, plus Ray start-up)",
        model="tiny", steps=4, batch_size=8, lr=1e-3, eval_limit=8, curve_limit=4, curve_points=1,
        max_steps=8, rollout_batch=8, loader_seconds=1.0, job=_tabletop_job(4, 1, "global", test=0.5)),
    "smoke": LearnSize(
        description="CPU, <= 15 min on 2 cores: tiny model, tabletop only (both experts)",
        model="tiny", steps=700, batch_size=32, lr=1e-3, lr_schedule="cosine", eval_limit=96, curve_limit=32,
        curve_points=3,
        job=_tabletop_job(40, 4)),
    # budget (docs/training.md, "The cpu size's budget"): generation ~15-20 min, 30 min of training
    # (the cosine schedule decays over whichever binds first, 8,000 steps of 32 or the 30 minutes:
    # ~0.22 s per step idle with the compiled PointNet++ sampling, so the clock binds and the rate
    # still anneals to 0 under load), evaluations ~10-25 min (300 untrained + 300 trained rollouts
    # of <= 150 steps, 3 x 32 during training, the experts' and stand-still references)
    "cpu": LearnSize(
        description="CPU, <= 90 min on 2 cores: tiny model, the paper's scene mix (both experts), 30 min of training",
        model="tiny", steps=8000, batch_size=32, lr=1e-3, lr_schedule="cosine", minutes=30.0, eval_limit=300,
        curve_limit=32, curve_points=3, job=_paper_mix_job(240, 4, 8)),
    "gpu": LearnSize(
        description="one GPU, <= 8 min in all on a 16-core machine: the paper's model, 2.5 min of training, AMP",
        model="mpinets", steps=100_000, batch_size=64, lr=4e-4, minutes=2.5, device="auto", amp=True, workers=None,
        threads=None, eval_limit=100, curve_limit=25, curve_points=2, rollout_batch=100,
        job=_paper_mix_job(160, 4, 8)),
}


# ----------------------------------------------------------------------------------------- data
def generate(size: LearnSize, seed: int, out: str, log) -> str:
    """Generate the size's dataset with ``mpigen generate`` (a subprocess: the real pipeline) into
    OUT/data-seed<seed>; an existing complete dataset there is reused. Returns its path."""
    import yaml

    data = os.path.join(out, f"data-seed{seed}")
    if os.path.exists(os.path.join(data, "manifest.json")) and os.path.exists(os.path.join(data, "index.parquet")):
        log(f"reusing {data}")
        return data
    os.makedirs(out, exist_ok=True)
    job = os.path.join(out, f"job-seed{seed}.yaml")
    with open(job, "w") as f:
        yaml.safe_dump({**size.job, "seed": seed, "output": data}, f, sort_keys=False)
    cmd = [sys.executable, "-m", "mpigen", "generate", "--config", job, "--out", data, "--seed", str(seed), "--no-progress"]
    log("generating: " + " ".join(cmd))
    t0, load0 = time.perf_counter(), os.getloadavg()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"mpigen generate failed ({r.returncode}):\n{r.stderr[-3000:]}")
    seconds = time.perf_counter() - t0
    with open(os.path.join(out, f"generate-seed{seed}.json"), "w") as f:
        json.dump({"generate_seconds": seconds, "generate_load_start": list(load0),
                   "generate_load_end": list(os.getloadavg()), "command": cmd}, f, indent=1)
    log(f"generated in {seconds:.1f} s: " + r.stdout.strip().splitlines()[0])
    return data


def generation_record(data: str) -> dict:
    """The wall time and load of the generation that wrote ``data`` (OUT/generate-seed<seed>.json
    beside OUT/data-seed<seed>, written by :func:`generate`); empty for a dataset made elsewhere."""
    name = os.path.basename(os.path.normpath(data))
    path = os.path.join(os.path.dirname(os.path.normpath(data)), name.replace("data-", "generate-", 1) + ".json")
    if not name.startswith("data-") or not os.path.exists(path):
        return {}
    with open(path) as f:
        rec = json.load(f)
    return {k: rec[k] for k in ("generate_seconds", "generate_load_start", "generate_load_end")}


def expert_attempts(path: str, split: str = "test") -> dict:
    """The experts' acceptance on the split's *attempted* problems (the index, rejected rows included)."""
    from schemas.reader import open_dataset

    table = open_dataset(path).read_index(columns=["accepted", "expert"], split=split).to_pydict()
    n = len(table["accepted"])
    out = {"attempted": n, "accepted_pct": 100.0 * sum(table["accepted"]) / n if n else float("nan")}
    for e in sorted(set(table["expert"])):
        acc = [a for a, x in zip(table["accepted"], table["expert"]) if x == e]
        out[f"{e}_accepted_pct"] = 100.0 * sum(acc) / len(acc)
    return out


# ----------------------------------------------------------------------------------------- GPU
class GpuMonitor:
    """Samples GPU utilisation [%] once a second (torch.cuda.utilization, else nvidia-smi) in a thread."""

    def __init__(self, device):
        self.device, self.samples, self._stop = device, [], threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _read(self) -> float | None:
        import torch

        try:
            return float(torch.cuda.utilization(self.device))
        except Exception:  # no pynvml: ask nvidia-smi
            try:
                r = subprocess.run(["nvidia-smi", "--query-gpu=utilization.gpu", "--format=csv,noheader,nounits",
                                    f"--id={self.device.index or 0}"], capture_output=True, text=True, timeout=5)
                return float(r.stdout.strip().splitlines()[0])
            except Exception:
                return None

    def _loop(self):
        while not self._stop.wait(1.0):
            v = self._read()
            if v is not None:
                self.samples.append(v)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=10)

    def summary(self) -> dict:
        s = sorted(self.samples)
        if not s:
            return {"gpu_util_mean_pct": "n/a", "gpu_util_median_pct": "n/a", "gpu_util_samples": 0}
        return {"gpu_util_mean_pct": sum(s) / len(s), "gpu_util_median_pct": s[len(s) // 2], "gpu_util_samples": len(s)}


def loader_rate(trainer, seconds: float = 6.0) -> float:
    """Samples/s one process builds from the trainer's stream (no training): a DataLoader worker's rate."""
    trainer.stream.set_epoch(0)
    n, t0 = 0, time.perf_counter()
    for batch in trainer.stream:
        n += int(batch["configuration"].shape[0])
        if time.perf_counter() - t0 > seconds:
            break
    return n / max(time.perf_counter() - t0, 1e-9)


# ----------------------------------------------------------------------------------------- run
def _trainer(size: LearnSize, data: str, *, seed: int, out: str, steps: int, minutes: float | None, device: str,
             workers: int):
    """A fresh :class:`training.trainer.Trainer` of the size on ``data`` in OUT/run-<dataset name>."""
    from training.trainer import TrainConfig, Trainer

    run_dir = os.path.join(out, "run-" + os.path.basename(os.path.normpath(data)))
    if os.path.exists(run_dir):
        import shutil

        shutil.rmtree(run_dir)
    cfg = TrainConfig(dataset=data, out=run_dir, steps=steps, batch_size=size.batch_size, lr=size.lr,
                      lr_schedule=size.lr_schedule, model=size.model, device=device, amp=size.amp, workers=workers,
                      seed=seed, checkpoint_every=0, max_seconds=None if minutes is None else 60.0 * minutes,
                      cloud_points=tuple(size.cloud_points), noise_std=size.noise_std)
    return Trainer(cfg)


class _Curve:
    """The evaluations during training: a subset of the test problems at ``size.curve_points`` evenly
    spaced points of the budget (steps, or training seconds under a time budget), as the trainer's
    ``progress`` hook; their time is booked in ``trainer.paused_s``."""

    def __init__(self, size: LearnSize, trainer, evaluate, curve_problems, log):
        self.trainer, self.evaluate, self.problems, self.log = trainer, evaluate, curve_problems, log
        self.ids = {int(i) for p in curve_problems for i in p.problem_id}
        self.marks = [(k + 1) / (size.curve_points + 1) for k in range(size.curve_points)]
        self.points: list[dict] = []
        self.t_start = time.perf_counter()

    def of_rows(self, rows) -> dict:
        """The curve's problems out of a full evaluation (saves a second rollout)."""
        from training.rollout import summarize

        return summarize([r for r in rows if r["problem_id"] in self.ids])

    def add(self, step: int, train_seconds: float, summary: dict) -> None:
        self.points.append({"step": step, "train_seconds": train_seconds, **_pick(summary)})

    def __call__(self, row) -> None:
        trainer, cfg = self.trainer, self.trainer.config
        if not self.marks:
            return
        budget = cfg.max_seconds
        done = (time.perf_counter() - self.t_start - trainer.paused_s) / budget if budget else row["step"] / cfg.steps
        if done >= self.marks[0] and row["step"] < cfg.steps:
            self.marks.pop(0)
            t0 = time.perf_counter()
            _, s = self.evaluate(self.problems)
            self.add(row["step"], t0 - self.t_start - trainer.paused_s, s)
            self.log(f"step {row['step']}: loss {row['loss']:.4g}; {_brief(s)}")
            trainer.paused_s += time.perf_counter() - t0


def device_report(trainer, samples_per_s: float, loader_sps: float | None, monitor) -> dict:
    """GPU utilisation, peak GPU memory, DataLoader workers and the workers needed to feed the
    training rate (⌈samples/s ÷ samples/s one process builds⌉); "n/a" where not measured (no
    CUDA device, no utilisation reading, the stream not timed alone)."""
    import numpy as np
    import torch

    out = {"workers": trainer.config.workers, "gpu_util_mean_pct": "n/a", "gpu_util_median_pct": "n/a",
           "gpu_util_samples": 0, "peak_gpu_memory_gib": "n/a", "loader_samples_per_s_per_process": "n/a",
           "workers_needed": "n/a"}
    if monitor is not None:
        out.update(monitor.summary())
    if trainer.device.type == "cuda":
        out["peak_gpu_memory_gib"] = torch.cuda.max_memory_allocated(trainer.device) / 2**30
    if loader_sps:
        out["loader_samples_per_s_per_process"] = loader_sps
        out["workers_needed"] = int(np.ceil(samples_per_s / max(loader_sps, 1e-9)))
    return out


def _run_monitored(trainer, progress):
    """``trainer.run(progress)`` with GPU utilisation sampled on CUDA: (summary, the GpuMonitor or None)."""
    monitor = GpuMonitor(trainer.device) if trainer.device.type == "cuda" else None
    if monitor:
        monitor.__enter__()
    try:
        return trainer.run(progress=progress), monitor
    finally:
        if monitor:
            monitor.__exit__()


def train_and_evaluate(size: LearnSize, data: str, eval_problems, *, seed: int, out: str, steps: int,
                       minutes: float | None, device: str, workers: int, log, untrained_cache: dict | None = None) -> dict:
    """Train on ``data`` for the budget and evaluate on ``eval_problems`` (training.rollout.SplitProblems).

    ``untrained_cache``: a dict shared by the runs of one comparison; the untrained network (same
    architecture and seed, so the same weights) on the same problems is rolled out once. The stream
    is timed alone (:func:`loader_rate`) on CUDA or with DataLoader workers, and GPU utilisation is
    sampled on CUDA (:func:`device_report`).
    """
    from training.pointcloud import PointCloudSampler
    from training.rollout import RolloutConfig, evaluate_split

    trainer = _trainer(size, data, seed=seed, out=out, steps=steps, minutes=minutes, device=device, workers=workers)
    rcfg = RolloutConfig(max_steps=size.max_steps)
    sampler = PointCloudSampler(*size.cloud_points)
    total = sum(len(p.trajectories) for p in eval_problems)

    def evaluate(problems):
        t0 = time.perf_counter()
        rows, summary = evaluate_split(data, "test", trainer.model, problems=problems, config=rcfg,
                                       batch_size=size.rollout_batch, device=trainer.device, seed=seed,
                                       sampler=sampler)
        summary["eval_seconds"] = time.perf_counter() - t0
        return rows, summary

    log(f"{size.model} policy ({trainer.model.num_parameters():,} parameters) on {trainer.device}; "
        f"{trainer.stream.num_samples:,} training samples an epoch; evaluating {total} test problems")
    cache = untrained_cache if untrained_cache is not None else {}
    if "rows" not in cache:
        cache["rows"], cache["summary"] = evaluate(eval_problems)
    untrained = cache["summary"]
    curve = _Curve(size, trainer, evaluate, _subset(eval_problems, size.curve_limit), log)
    curve.add(0, 0.0, curve.of_rows(cache["rows"]))
    log(f"untrained: {_brief(untrained)} ({untrained['eval_seconds']:.1f} s)")
    loader_sps = None
    if trainer.device.type == "cuda" or workers > 0:
        loader_sps = loader_rate(trainer, size.loader_seconds)
        log(f"one process builds {loader_sps:.0f} samples/s")
    curve.t_start = time.perf_counter()
    summary, monitor = _run_monitored(trainer, curve)
    train_seconds = summary["elapsed_s"] - trainer.paused_s
    rows, trained = evaluate(eval_problems)
    train_samples = summary["steps"] * size.batch_size
    sps = train_samples / max(train_seconds, 1e-9)
    curve.add(summary["steps"], train_seconds, curve.of_rows(rows))
    log(f"trained {summary['steps']} steps in {train_seconds:.1f} s: {_brief(trained)} ({trained['eval_seconds']:.1f} s)")
    return {
        "data": data,
        **{k: trained[k] for k in POLICY_KEYS},
        **{f"untrained_{k}": untrained[k] for k in POLICY_KEYS},
        "test_problems": total, "train_samples": train_samples, "train_steps": summary["steps"],
        "train_seconds": train_seconds, "train_samples_per_s": sps, "epoch_samples": trainer.stream.num_samples,
        "final_loss": summary["final_loss"], "eval_seconds": trained["eval_seconds"],
        "untrained_eval_seconds": untrained["eval_seconds"], "curve_eval_seconds": trainer.paused_s,
        "parameters": trainer.model.num_parameters(),
        **device_report(trainer, sps, loader_sps, monitor),
        "curve": curve.points,
        "history": [{k: r[k] for k in ("step", "loss", "point_match", "collision")} for r in trainer.history],
        "trained_summary": trained,
        "untrained_summary": untrained,
    }


def _subset(problems, limit: int):
    """The first ``limit`` trajectories of a list of SplitProblems (the list itself when it has no more)."""
    if sum(len(p.trajectories) for p in problems) <= limit:
        return problems
    out, left = [], limit
    for p in problems:
        if left <= 0:
            break
        k = min(left, len(p.trajectories))
        out.append(dataclasses.replace(p, trajectories=p.trajectories[:k], targets=p.targets[:k],
                                       problem_id=p.problem_id[:k], scene_row=p.scene_row[:k]))
        left -= k
    return out


def _pick(summary: dict) -> dict:
    return {k: summary[k] for k in ("success_pct", "position_error_cm_median", "orientation_error_deg_median",
                                    "env_collision_pct")}


def _brief(s: dict) -> str:
    return (f"success {s['success_pct']:.1f} %, median error {s['position_error_cm_median']:.1f} cm / "
            f"{s['orientation_error_deg_median']:.1f}°, env collision {s['env_collision_pct']:.1f} %")


# ----------------------------------------------------------------------------------------- output
_COLUMNS = (("problems", "problems", "{:.0f}"), ("success_pct", "success %", "{:.1f}"),
            ("env_collision_pct", "env coll %", "{:.1f}"), ("self_collision_pct", "self coll %", "{:.1f}"),
            ("joint_limit_pct", "joint lim %", "{:.1f}"), ("within_1cm_pct", "< 1 cm %", "{:.1f}"),
            ("within_15deg_pct", "< 15° %", "{:.1f}"), ("position_error_cm_median", "median pos cm", "{:.2f}"),
            ("orientation_error_deg_median", "median rot °", "{:.1f}"), ("smooth_pct", "smooth %", "{:.1f}"),
            ("mean_steps", "steps", "{:.1f}"))


def table(rows: list[tuple[str, dict]]) -> str:
    """Markdown table of (label, summary) rows in the paper's Table 1 columns."""
    head = "| policy | " + " | ".join(c[1] for c in _COLUMNS) + " |"
    sep = "|---" * (len(_COLUMNS) + 1) + "|"
    lines = [head, sep]
    for label, s in rows:
        lines.append(f"| {label} | " + " | ".join(fmt.format(s[k]) for k, _, fmt in _COLUMNS) + " |")
    return "\n".join(lines)


def plot(results: list[dict], labels: list[str], path: str) -> None:
    """PNG: loss curves per step (left), success % and median final position error per step (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=100)
    ax3 = ax2.twinx()
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    for res, label, color in zip(results, labels, colors):
        h = res["history"]
        steps = np.array([r["step"] for r in h])
        for key, style in (("loss", "-"), ("collision", ":")):
            y = np.array([r[key] for r in h], float)
            k = max(1, len(y) // 40)
            smooth = np.convolve(y, np.ones(k) / k, "valid")
            ax1.plot(steps[k - 1 :], np.maximum(smooth, 1e-8), style, color=color, lw=1.4,
                     label=f"{label}: {key}" + (f" (mean of {k})" if k > 1 else ""))
        c = res["curve"]
        x = [p["step"] for p in c]
        ax2.plot(x, [p["success_pct"] for p in c], "o-", color=color, label=f"{label}: success %")
        ax3.plot(x, [p["position_error_cm_median"] for p in c], "s--", color=color, alpha=0.7,
                 label=f"{label}: median position error")
    ax1.set_yscale("log")
    ax1.set_xlabel("step")
    ax1.set_ylabel("training loss")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=7)
    ax2.set_xlabel("step")
    ax2.set_ylabel("success on test problems [%]")
    ax3.set_ylabel("median final position error [cm]")
    ax3.set_yscale("log")
    ax2.set_ylim(-2, 102)
    ax2.grid(True, alpha=0.3)
    h2, l2 = ax2.get_legend_handles_labels()
    h3, l3 = ax3.get_legend_handles_labels()
    ax2.legend(h2 + h3, l2 + l3, fontsize=7, loc="center right")
    fig.suptitle(f"MπNets policy: loss and closed-loop rollouts on held-out test scenes ({results[0]['size']})")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _device_name(device: str) -> str:
    import torch

    if device != "cpu" and torch.cuda.is_available():
        return torch.cuda.get_device_name(0)
    return f"CPU ({platform.machine()}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads)"


# ----------------------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="smoke", choices=sorted(SIZES), help="benchmark size (default smoke)")
    parser.add_argument("--data", default=None, help="dataset to train on and evaluate (default: generate one)")
    parser.add_argument("--compare", nargs=2, metavar=("PATH_A", "PATH_B"), default=None,
                        help="train with the same budget and seed on two datasets; side-by-side table")
    parser.add_argument("--eval-data", default=None,
                        help="dataset whose test split is evaluated (default: --data, or PATH_A with --compare)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated job, the stream, weights and rollouts")
    parser.add_argument("--steps", type=int, default=None, help="override the size's optimiser steps")
    parser.add_argument("--minutes", type=float, default=None, help="override the size's training budget [min]")
    parser.add_argument("--eval-limit", type=int, default=None, help="override the number of test problems evaluated")
    parser.add_argument("--max-steps", type=int, default=None, help="override the rollout step limit (the paper's 150)")
    parser.add_argument("--lr", type=float, default=None, help="override the Adam learning rate")
    parser.add_argument("--batch-size", type=int, default=None, help="override the batch size")
    parser.add_argument("--noise", type=float, default=None, help="override the input joint noise σ [rad]")
    parser.add_argument("--cloud", type=int, nargs=3, default=None, metavar=("ROBOT", "OBSTACLE", "TARGET"),
                        help="override the points per cloud (training and rollouts)")
    parser.add_argument("--curve-points", type=int, default=None, help="override the intermediate evaluations")
    parser.add_argument("--device", default=None, help="override the size's device (cpu | auto | cuda)")
    parser.add_argument("--workers", type=int, default=None, help="override the DataLoader workers")
    parser.add_argument("--threads", type=int, default=None, help="override torch's intra-op threads")
    parser.add_argument("--out", default=None, help="output folder (default runs/learn-<size>)")
    parser.add_argument("--results", default=None, help="result JSON (default bench/results/learn-<size>.json)")
    parser.add_argument("--overfit", default=None, metavar="PROFILE",
                        help="diagnosis instead of the benchmark: train on two synthetic trajectories with this time "
                             "profile (training.synthetic.PROFILES) and roll out on them (see overfit())")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return parser


def overfit(profile: str, steps: int, noise_std: float, lr: float = 2e-3, seed: int = 1, out: str = "runs/overfit") -> dict:
    """Can the policy learn what it is trained on? Two synthetic straight joint-space motions (one
    scene, :func:`training.synthetic.write_synthetic_dataset`) timed by ``profile``; the tiny network
    with small clouds (256 / 512 / 64) trains ``steps`` × 8 samples at ``lr`` (cosine) with input
    noise ``noise_std``, then rolls out closed-loop (80 steps) from both starts. Returns the final
    position errors [cm] of the untrained and trained network and of standing still."""
    import numpy as np
    import torch

    from training.pointcloud import PointCloudSampler
    from training.rollout import RolloutConfig, evaluate_split, load_split_problems
    from training.synthetic import write_synthetic_dataset
    from training.trainer import TrainConfig, Trainer

    torch.set_num_threads(1)
    ds = write_synthetic_dataset(os.path.join(out, f"ds-{profile}"), shards=1, scenes_per_shard=1,
                                 problems_per_scene=2, seed=5, max_cuboids=3, max_cylinders=1, profile=profile)
    cloud = (256, 512, 64)
    trainer = Trainer(TrainConfig(dataset=ds, out=os.path.join(out, f"run-{profile}"), steps=steps, batch_size=8,
                                  model="tiny", lr=lr, lr_schedule="cosine", noise_std=noise_std, cloud_points=cloud,
                                  loss_points=128, checkpoint_every=0, seed=seed, device="cpu"))
    problems = load_split_problems(ds, "train")

    def errors(model, probs):
        rows, _ = evaluate_split(ds, "train", model, problems=probs, config=RolloutConfig(max_steps=80),
                                 sampler=PointCloudSampler(*cloud), seed=0)
        return [round(100.0 * r["position_error_m"], 2) for r in rows]

    t0 = time.process_time()
    untrained = errors(trainer.model, problems)
    summary = trainer.run()
    trained = errors(trainer.model, problems)
    still = errors(None, [dataclasses.replace(p, trajectories=p.trajectories[:, :1]) for p in problems])
    return {"overfit": profile, "steps": steps, "noise_std": noise_std, "lr": lr, "untrained_cm": untrained,
            "trained_cm": trained, "standstill_cm": still, "trained_cm_median": float(np.median(trained)),
            "final_loss": summary["final_loss"], "cpu_seconds": time.process_time() - t0,
            "load_average": list(os.getloadavg())}


def _size_of(args) -> LearnSize:
    """The named size with the command line's overrides."""
    over = {k: v for k, v in (("steps", args.steps), ("minutes", args.minutes), ("eval_limit", args.eval_limit),
                              ("device", args.device), ("workers", args.workers), ("threads", args.threads),
                              ("lr", args.lr), ("batch_size", args.batch_size), ("curve_points", args.curve_points),
                              ("max_steps", args.max_steps), ("noise_std", args.noise),
                              ("cloud_points", tuple(args.cloud) if args.cloud else None)) if v is not None}
    return dataclasses.replace(SIZES[args.size], **over)


def _references(eval_data: str, problems, log) -> tuple[dict, dict, dict]:
    """(the experts' stored trajectories' summary, the stand-still summary, the experts' acceptance on
    the attempted test problems) on the evaluated problems."""
    from training.rollout import evaluate_split

    t0 = time.perf_counter()
    _, expert = evaluate_split(eval_data, "test", problems=problems)
    expert["eval_seconds"] = time.perf_counter() - t0
    # the "stand still" reference: the start configuration as the whole trajectory (zero displacement)
    still_problems = [dataclasses.replace(p, trajectories=p.trajectories[:, :1]) for p in problems]
    t0 = time.perf_counter()
    _, still = evaluate_split(eval_data, "test", problems=still_problems)
    still["eval_seconds"] = time.perf_counter() - t0
    attempts = expert_attempts(eval_data)
    log(f"experts' stored trajectories on {expert['problems']} test problems: {_brief(expert)}; "
        f"acceptance on the {attempts['attempted']} attempted: {attempts['accepted_pct']:.1f} %")
    return expert, still, attempts


def _datasets(args, size: LearnSize, out: str, log) -> list[str] | None:
    """The datasets to train on (generated when none is given); None after a one-line error."""
    from schemas.reader import open_dataset

    if args.compare:
        datasets = list(args.compare)
    elif args.data:
        datasets = [args.data]
    else:
        datasets = [generate(size, args.seed, out, log)]
    for d in datasets:
        try:
            open_dataset(d)
        except Exception as exc:  # missing or foreign dataset: one line, exit 2
            print(f"bench/learn.py: error: {d}: {exc}", file=sys.stderr)
            return None
    return datasets


def _device(size: LearnSize) -> tuple[str | None, int]:
    """(the device to train on, or None after a one-line error; the DataLoader workers)."""
    import torch

    if size.threads:
        torch.set_num_threads(size.threads)
    device = size.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        print(f"bench/learn.py: error: device {device!r} requested but torch sees no CUDA device", file=sys.stderr)
        return None, 0
    cores = os.cpu_count() or 2
    workers = size.workers if size.workers is not None else (min(8, max(0, cores - 2)) if device != "cpu" else 0)
    return device, workers


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.overfit:
        print(json.dumps(overfit(args.overfit, args.steps or 300, 0.0 if args.noise is None else args.noise,
                                 lr=args.lr or 2e-3, out=args.out or "runs/overfit")))
        return 0
    t_wall = time.perf_counter()
    load_start = os.getloadavg()
    size = _size_of(args)
    out = args.out or os.path.join("runs", f"learn-{args.size}")
    os.makedirs(out, exist_ok=True)

    def log(msg):
        if not args.quiet:
            print(f"[learn {time.perf_counter() - t_wall:6.1f} s] {msg}", file=sys.stderr, flush=True)

    from training.rollout import load_split_problems

    device, workers = _device(size)
    if size.device == "auto" and device == "cpu":
        log("warning: torch sees no CUDA device; this size trains on the CPU (a CPU-only torch build?)")
    t_data = time.perf_counter()
    datasets = _datasets(args, size, out, log) if device else None
    if datasets is None:
        return 2
    data_seconds = time.perf_counter() - t_data
    eval_data = args.eval_data or datasets[0]
    problems = load_split_problems(eval_data, "test", limit=size.eval_limit)
    if not problems:
        print(f"bench/learn.py: error: {eval_data} has no committed test trajectories to evaluate on", file=sys.stderr)
        return 2
    expert, still, attempts = _references(eval_data, problems, log)
    results = []
    untrained_cache: dict = {}
    for d in datasets:
        res = train_and_evaluate(size, d, problems, seed=args.seed, out=out, steps=size.steps, minutes=size.minutes,
                                 device=device, workers=workers, log=log, untrained_cache=untrained_cache)
        res["size"] = args.size
        results.append(res)
    common = {"bench": "learn", "size": args.size, "device": _device_name(device), "model": size.model,
              "seed": args.seed, "eval_data": eval_data, "test_problems": expert["problems"],
              "max_rollout_steps": size.max_steps, "steps": size.steps, "batch_size": size.batch_size, "lr": size.lr,
              "lr_schedule": size.lr_schedule, "noise_std": size.noise_std, "cloud_points": list(size.cloud_points),
              "minutes": size.minutes,
              "data_seconds": data_seconds, **generation_record(datasets[0]), "load_average_start": list(load_start)}
    _report(args, size, out, datasets, results, (expert, still, attempts), common, t_wall)
    return 0


def _report(args, size: LearnSize, out: str, datasets: list[str], results: list[dict], references, common: dict,
            t_wall: float) -> None:
    """Print the tables and the JSON line; write OUT/learn.png, OUT/result.json and the result JSON."""
    import torch

    expert, still, attempts = references
    labels = [os.path.basename(os.path.normpath(d)) for d in datasets]
    if len(set(labels)) < len(labels):
        labels = [f"{chr(65 + i)}: {lab}" for i, lab in enumerate(labels)]
    png = os.path.join(out, "learn.png")
    plot(results, labels, png)
    usage = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    common = {
        **common,
        "expert_success_pct": expert["success_pct"], "expert_position_error_cm_median": expert["position_error_cm_median"],
        "expert_attempted": attempts["attempted"], "expert_accepted_pct": attempts["accepted_pct"],
        "expert_eval_seconds": expert["eval_seconds"],
        "standstill_position_error_cm_median": still["position_error_cm_median"],
        "standstill_env_collision_pct": still["env_collision_pct"],
        "standstill_success_pct": still["success_pct"], "standstill_eval_seconds": still["eval_seconds"],
        "wall_seconds": time.perf_counter() - t_wall, "cpu_seconds": sum(u.ru_utime + u.ru_stime for u in usage),
        "load_average_end": list(os.getloadavg()), "cores": os.cpu_count(), "torch": torch.__version__, "plot": png,
    }
    slim = [{k: v for k, v in r.items() if k not in ("history", "curve", "trained_summary", "untrained_summary")}
            for r in results]
    rows = [("experts (stored trajectories)", expert), ("stand still (zero displacement)", still)]
    for r, lab in zip(results, labels):
        rows += [(f"untrained ({lab})" if len(results) > 1 else "untrained", r["untrained_summary"]),
                 (f"trained ({lab})" if len(results) > 1 else "trained", r["trained_summary"])]
    print(table(rows))
    budget = ", ".join(f"{lab}: {r['train_steps']} steps × {size.batch_size} = {r['train_samples']} samples in "
                       f"{r['train_seconds']:.0f} s" for r, lab in zip(results, labels))
    print(f"\ntrain: {budget}; expert acceptance on the attempted test problems {attempts['accepted_pct']:.1f} %; plot {png}")
    print("device: " + "; ".join(f"{lab}: {_device_line(r)}" for r, lab in zip(results, labels)))
    if len(results) > 1:
        print("\n" + compare_table(results, labels))
        line = {**common, "compare": slim, "labels": labels}
    else:
        line = {**common, **slim[0]}
    full = {**line, "results": results, "expert_summary": expert, "expert_attempts": attempts}
    with open(os.path.join(out, "result.json"), "w") as f:
        json.dump(full, f, indent=1, default=float)
    target = args.results or os.path.join(_HERE, "results", f"learn-{args.size}.json")
    os.makedirs(os.path.dirname(target), exist_ok=True)
    with open(target, "w") as f:
        json.dump(line, f, indent=1, default=float)
    print(json.dumps(line, default=float))


def _device_line(r: dict) -> str:
    def fmt(v, spec):
        return v if isinstance(v, str) else format(v, spec)

    return (f"{r['train_samples_per_s']:.0f} samples/s, GPU utilisation mean {fmt(r['gpu_util_mean_pct'], '.0f')}"
            f" ({r['gpu_util_samples']} samples of %), peak GPU memory {fmt(r['peak_gpu_memory_gib'], '.2f')} GiB, "
            f"{r['workers']} DataLoader workers, one process builds "
            f"{fmt(r['loader_samples_per_s_per_process'], '.0f')} samples/s, workers needed {r['workers_needed']}")


def compare_table(results: list[dict], labels: list[str]) -> str:
    """Side-by-side markdown table of two (or more) training runs."""
    keys = (("train_samples", "{:.0f}"), ("train_seconds", "{:.0f}"), ("final_loss", "{:.4g}"),
            ("success_pct", "{:.1f}"), ("env_collision_pct", "{:.1f}"), ("self_collision_pct", "{:.1f}"),
            ("position_error_cm_median", "{:.2f}"), ("orientation_error_deg_median", "{:.1f}"),
            ("within_1cm_pct", "{:.1f}"), ("smooth_pct", "{:.1f}"), ("untrained_position_error_cm_median", "{:.2f}"))
    lines = ["| metric | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|"]
    for k, fmt in keys:
        lines.append(f"| {k} | " + " | ".join(fmt.format(r[k]) for r in results) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # ompl may be imported through experts/ (it crashes in interpreter teardown)
