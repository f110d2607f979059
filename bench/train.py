"""Training step time and samples/s of the MπNets policy (paper-size network by default).

Self-contained: writes a small synthetic dataset (training.synthetic) to a temporary folder, runs
``--steps`` optimiser steps of :class:`training.Trainer` on ``--device`` (cpu or cuda) and reports
the median step time after ``--warmup`` steps, split into waiting for data and the step itself.
Prints one JSON line (and a markdown table), writes bench/results/train-<device>.json.

    .venv/bin/python bench/train.py                              # CPU, batch 8
    python bench/train.py --device cuda --batch-size 64 --amp   # on a GPU machine (float16 + GradScaler)
    .venv/bin/python bench/train.py --model tiny --batch-size 4 --steps 2 --amp --amp-dtype float16  # CPU dry run

``--workers`` defaults to 0 on CPU and to min(4, cores // 2) DataLoader workers on CUDA.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

# bench/robot.py would shadow the `robot` package: drop this folder from the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N")
    parser.add_argument("--model", default="mpinets", help="registered policy size (default: the paper's)")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--steps", type=int, default=12, help="timed steps (after warm-up)")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--workers", type=int, default=None,
                        help="DataLoader workers (default: 0 on CPU, min(4, cores // 2) on CUDA)")
    parser.add_argument("--amp", action="store_true",
                        help="mixed precision (float16 + GradScaler on CUDA, bfloat16 on CPU)")
    parser.add_argument("--amp-dtype", default="auto", choices=("auto", "float16", "bfloat16"),
                        help="autocast dtype with --amp (default auto)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (CPU)")
    parser.add_argument("--out", default=None, help="result file (default bench/results/train-<device>.json)")
    args = parser.parse_args(argv)

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from training.synthetic import write_synthetic_dataset
    from training.trainer import TrainConfig, Trainer

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"bench/train.py: error: device {args.device!r} requested but torch sees no CUDA device", file=sys.stderr)
        return 2
    if args.workers is None:
        args.workers = 0 if args.device == "cpu" else min(4, (os.cpu_count() or 2) // 2)
    tmp = tempfile.TemporaryDirectory()
    data = write_synthetic_dataset(os.path.join(tmp.name, "ds"), shards=2, scenes_per_shard=8,
                                   problems_per_scene=8, seed=0, max_cuboids=24, max_cylinders=8)
    total = args.warmup + args.steps
    cfg = TrainConfig(dataset=data, out=os.path.join(tmp.name, "run"), steps=total, batch_size=args.batch_size,
                      model=args.model, device=args.device, amp=args.amp, amp_dtype=args.amp_dtype, workers=args.workers,
                      checkpoint_every=0)
    try:
        trainer = Trainer(cfg)
    except ValueError as exc:  # e.g. --device cuda on a machine without CUDA
        print(f"bench/train.py: error: {exc}", file=sys.stderr)
        tmp.cleanup()
        return 2
    dev = trainer.device
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
    data_s, step_s = [], []
    trainer.stream.set_epoch(0)
    loader = iter(trainer._loader())
    for i in range(total):
        t0 = time.perf_counter()
        try:
            batch = next(loader)
        except StopIteration:
            trainer.epoch += 1
            trainer.stream.set_epoch(trainer.epoch)
            loader = iter(trainer._loader())
            batch = next(loader)
        t1 = time.perf_counter()
        trainer.train_step(batch)
        trainer.step += 1
        sync()
        t2 = time.perf_counter()
        if i >= args.warmup:
            data_s.append(t1 - t0)
            step_s.append(t2 - t1)
    per_step = [a + b for a, b in zip(data_s, step_s)]
    med = statistics.median(per_step)
    device_name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"CPU ({platform.machine()}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads)"
    result = {
        "bench": "train",
        "device": device_name,
        "model": args.model,
        "parameters": trainer.model.num_parameters(),
        "batch_size": args.batch_size,
        "amp": bool(trainer.amp),
        "amp_dtype": str(trainer.amp_dtype).replace("torch.", "") if trainer.amp else None,
        "grad_scaler": trainer.scaler.is_enabled(),
        "peak_gpu_memory_gib": torch.cuda.max_memory_allocated(dev) / 2**30 if dev.type == "cuda" else None,
        "workers": args.workers,
        "steps_timed": args.steps,
        "median_step_s": med,
        "median_data_wait_s": statistics.median(data_s),
        "median_compute_s": statistics.median(step_s),
        "samples_per_s": args.batch_size / med,
        "load_average": os.getloadavg()[0],
        "torch": torch.__version__,
    }
    out = args.out or os.path.join(_HERE, "results", f"train-{dev.type}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    print(json.dumps(result))
    print(f"\n| device | model | batch | AMP | workers | step [s] | data wait [s] | samples/s |\n|---|---|---|---|---|---|---|---|\n"
          f"| {device_name} | {args.model} | {args.batch_size} | {result['amp']} | {args.workers} | {med:.3f} | "
          f"{result['median_data_wait_s']:.3f} | {result['samples_per_s']:.1f} |")
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
