"""Multi-process data-parallel training without ``torchrun``: :func:`launch` spawns ``nproc``
worker processes on this machine, joins them into one ``torch.distributed`` group over TCP on
127.0.0.1 (gloo on CPU, NCCL with one GPU per process on CUDA) and runs :class:`Trainer` in each.

    from training.distributed import launch
    summary = launch(TrainConfig(dataset="data/demo", device="cpu", model="tiny"), nproc=2)

``mpigen train PATH --nproc N`` calls it. Every rank streams its own blocks of the epoch (see
:mod:`training.sampling`), DDP averages the gradients, rank 0 alone writes metrics and checkpoints.

Each rank leaves a small JSON report in ``report_dir`` (a temporary folder unless given):
``rank-R.json`` with the run summary, a SHA-256 of its parameters (equal on every rank when the
gradients are synchronised) and, with ``record_samples``, the (problem_id, timestep) of every
sample it trained on, in order. The arguments cross to the workers as JSON, never as pickles of
project objects.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import tempfile
from datetime import timedelta

import torch

__all__ = ["launch", "free_port", "parameter_digest", "read_reports"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def parameter_digest(model: torch.nn.Module) -> str:
    """SHA-256 over the bytes of every parameter and buffer, in ``state_dict`` order."""
    h = hashlib.sha256()
    for name, value in model.state_dict().items():
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def read_reports(report_dir: str | os.PathLike, nproc: int) -> list[dict]:
    """The ``rank-R.json`` reports of a :func:`launch`, ordered by rank."""
    out = []
    for rank in range(nproc):
        with open(os.path.join(os.fspath(report_dir), f"rank-{rank}.json")) as f:
            out.append(json.load(f))
    return out


def _worker(rank: int, nproc: int, port: int, config_json: str, report_dir: str, record_samples: bool,
            threads: int, timeout_s: float) -> None:
    from training.trainer import TrainConfig, Trainer

    if threads > 0:
        torch.set_num_threads(threads)
    config = TrainConfig.from_json(json.loads(config_json))
    device = config.device
    use_cuda = device != "cpu" and torch.cuda.is_available()
    if use_cuda:
        torch.cuda.set_device(rank)
        config = TrainConfig.from_json({**config.to_json(), "device": f"cuda:{rank}"})
    torch.distributed.init_process_group(
        "nccl" if use_cuda else "gloo",
        init_method=f"tcp://127.0.0.1:{port}",
        rank=rank,
        world_size=nproc,
        timeout=timedelta(seconds=timeout_s),
    )
    try:
        trainer = Trainer(config)
        if config.resume:
            trainer.restore()
        samples: list[list[int]] = []
        if record_samples:
            step = trainer.train_step

            def recording_step(batch):
                samples.extend(zip(batch["problem_id"].tolist(), batch["timestep"].tolist()))
                return step(batch)

            trainer.train_step = recording_step
        summary = trainer.run()
        report = {
            "rank": rank,
            "world_size": nproc,
            "summary": summary,
            "parameters_sha256": parameter_digest(trainer.model),
            "samples": samples if record_samples else None,
        }
        tmp = os.path.join(report_dir, f".rank-{rank}.json.tmp")
        with open(tmp, "w") as f:
            json.dump(report, f)
        os.replace(tmp, os.path.join(report_dir, f"rank-{rank}.json"))
    finally:
        torch.distributed.destroy_process_group()


def _check_launch(config, nproc: int, start_method: str | None) -> str:
    """Validate a :func:`launch` request; returns the start method (the default picked by device)."""
    if nproc < 1:
        raise ValueError(f"nproc must be >= 1, got {nproc}")
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        raise ValueError("launch() starts its own process group; call it from a plain (non-distributed) process")
    wants_cuda = config.device != "cpu" and (config.device != "auto" or torch.cuda.is_available())
    if wants_cuda:
        if not torch.cuda.is_available():
            raise ValueError(f"device {config.device!r} requested but torch sees no CUDA device")
        if nproc > torch.cuda.device_count():
            raise ValueError(f"nproc {nproc} exceeds the {torch.cuda.device_count()} visible CUDA devices")
    if start_method is None:
        fork_ok = "fork" in torch.multiprocessing.get_all_start_methods()
        start_method = "spawn" if wants_cuda or not fork_ok else "fork"
    if start_method not in ("fork", "spawn"):
        raise ValueError(f"start_method must be fork or spawn, got {start_method!r}")
    return start_method


def launch(
    config,
    nproc: int,
    *,
    port: int | None = None,
    report_dir: str | os.PathLike | None = None,
    record_samples: bool = False,
    threads_per_process: int = 1,
    timeout_s: float = 600.0,
    start_method: str | None = None,
) -> dict:
    """Train ``config`` (a :class:`training.trainer.TrainConfig`) on ``nproc`` local processes.

    Args:
        nproc: processes (≥ 1); on CUDA one GPU each, so at most ``torch.cuda.device_count()``.
        port: rendezvous port on 127.0.0.1 (default: a free one).
        report_dir: where the ranks write ``rank-R.json`` (default: a temporary folder, removed).
        record_samples: list every trained (problem_id, timestep) in the reports.
        threads_per_process: torch intra-op threads per process (0: torch's default). One is right
            on a shared CPU; more intra-op threads than free cores made steps far slower here.
        timeout_s: collective-operation timeout.
        start_method: "fork" or "spawn"; default fork on CPU (the workers inherit the imported
            modules and the robot's surface-point caches: seconds less start-up per process) and
            spawn on CUDA (CUDA cannot be used in a forked child) or where fork is unavailable.

    Returns:
        rank 0's summary (as :func:`training.trainer.train`) plus ``world_size`` and ``reports``
        (the per-rank reports).

    Raises:
        ValueError: bad ``nproc`` or not enough GPUs.
        torch.multiprocessing.ProcessRaisedException: a rank failed (its traceback is included).
    """
    nproc = int(nproc)
    start_method = _check_launch(config, nproc, start_method)
    tmp = None
    if report_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="mpigen-ddp-")
        report_dir = tmp.name
    report_dir = os.fspath(report_dir)
    os.makedirs(report_dir, exist_ok=True)
    try:
        torch.multiprocessing.start_processes(
            _worker,
            args=(nproc, port or free_port(), json.dumps(config.to_json()), report_dir, bool(record_samples),
                  int(threads_per_process), float(timeout_s)),
            nprocs=nproc,
            join=True,
            start_method=start_method,
        )
        reports = read_reports(report_dir, nproc)
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {**reports[0]["summary"], "world_size": nproc, "reports": reports}
