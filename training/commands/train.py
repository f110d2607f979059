"""``mpigen train PATH``: train the MπNets policy from a dataset's train split.

Writes OUT/metrics.csv (one row per step), OUT/loss.png, OUT/config.json and OUT/checkpoints/.
``--resume`` continues from the latest checkpoint in OUT (same samples, same order).
``--nproc N`` runs N data-parallel processes on this machine (DDP over 127.0.0.1: gloo on CPU,
NCCL with one GPU each on CUDA); so does ``torchrun --nproc-per-node N -m mpigen.cli train ...``.
"""

from __future__ import annotations

import argparse
import os
import sys

from core.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from training.model import POLICY_CONFIGS

    parser.add_argument("path", metavar="PATH", help="dataset directory or fsspec URL")
    parser.add_argument("--steps", type=int, default=1000, help="optimiser steps to reach (default 1000)")
    parser.add_argument("--batch-size", type=int, default=32, help="samples per step and GPU (default 32)")
    parser.add_argument("--lr", type=float, default=4e-4, help="Adam learning rate (default 4e-4, the paper's)")
    parser.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"),
                        help="learning-rate schedule (default constant, the paper's)")
    parser.add_argument("--out", default="runs/mpinets", help="output folder (default runs/mpinets)")
    parser.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N (default auto)")
    parser.add_argument("--amp", action="store_true",
                        help="mixed precision: float16 + loss scaling on CUDA, bfloat16 on CPU")
    parser.add_argument("--amp-dtype", default="auto", choices=("auto", "float16", "bfloat16"),
                        help="autocast dtype with --amp (default auto: float16 on CUDA, bfloat16 on CPU)")
    parser.add_argument("--nproc", type=int, default=1,
                        help="data-parallel processes on this machine (DDP; gloo on CPU, one GPU each on CUDA)")
    parser.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (default 0)")
    parser.add_argument("--model", default="mpinets", choices=sorted(POLICY_CONFIGS),
                        help="network size (default mpinets: the paper's 19 M parameters)")
    parser.add_argument("--seed", type=int, default=0, help="seed of shuffle, noise, points and weights")
    parser.add_argument("--noise-std", type=float, default=0.015, help="input joint noise σ [rad] (default 0.015)")
    parser.add_argument("--collision-weight", type=float, default=5.0, help="collision loss weight (default 5)")
    parser.add_argument("--point-match-weight", type=float, default=1.0, help="point-match loss weight (default 1)")
    parser.add_argument("--checkpoint-every", type=int, default=500, help="steps between checkpoints (default 500)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import torch

    from schemas.reader import open_dataset
    from training.losses import LossWeights
    from training.trainer import TrainConfig, train

    open_dataset(args.path)  # a missing or foreign dataset fails here, before anything is written
    device = args.device
    distributed = torch.distributed.is_available() and torch.distributed.is_torchelastic_launched()
    if args.nproc < 1:
        raise UsageError(f"--nproc must be >= 1, got {args.nproc}")
    if args.nproc > 1 and distributed:
        raise UsageError("--nproc starts its own processes; under torchrun leave it out")
    if distributed:
        local = int(os.environ.get("LOCAL_RANK", "0"))  # set by torchrun
        use_cuda = device != "cpu" and torch.cuda.is_available()
        if use_cuda:
            torch.cuda.set_device(local)
            device = f"cuda:{local}"
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
    try:
        config = TrainConfig(
            dataset=args.path, out=args.out, steps=args.steps, batch_size=args.batch_size, lr=args.lr, lr_schedule=args.lr_schedule,
            model=args.model, device=device, amp=args.amp, amp_dtype=args.amp_dtype, workers=args.workers, seed=args.seed,
            noise_std=args.noise_std, checkpoint_every=args.checkpoint_every, resume=args.resume,
            loss=LossWeights(point_match=args.point_match_weight, collision=args.collision_weight),
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.nproc > 1:
        from training.distributed import launch

        summary = launch(config, args.nproc)
        _print_summary(summary)
        return 0
    progress = None
    bar = None
    rank0 = not distributed or torch.distributed.get_rank() == 0
    if rank0 and not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=config.steps, desc="train", unit="step", file=sys.stderr)

        def progress(row):
            bar.n = row["step"]
            bar.set_postfix(loss=f"{row['loss']:.4g}", refresh=False)
            bar.refresh()

    try:
        summary = train(config, progress=progress)
    finally:
        if bar is not None:
            bar.close()
        if distributed:
            torch.distributed.destroy_process_group()
    if rank0:
        _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    ranks = f" on {summary['world_size']} processes" if summary.get("world_size", 1) > 1 else ""
    print(
        f"trained {summary['steps']} steps (epoch {summary['epoch']}){ranks}, final loss {summary['final_loss']:.5g}, "
        f"{summary['samples_per_s']:.1f} samples/s; metrics, loss.png and checkpoints in {summary['out']}"
    )
