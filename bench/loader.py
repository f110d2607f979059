"""Loader throughput: fresh full MπNets samples (6272-point clouds) per second.

Builds a synthetic dataset in the real format (training.synthetic, scenes of up to 24 cuboids and
8 cylinders), then measures TrajectoryStream samples/s
  * in-process, one core (torch and BLAS limited to 1 thread, DataLoader num_workers=0), and
  * through a DataLoader with --workers worker processes (default 2),
for the compiled (numba) and the numpy point-cloud paths, with the stream yielding items (collated
by the DataLoader) or whole batches (``batched=True``, what the trainer uses). Writes bench/results/loader.json and prints a markdown table.

    .venv/bin/python bench/loader.py [--samples 8192] [--batch-size 64] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

# bench/robot.py would shadow the `robot` package: drop this folder from the import path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]


def _measure(stream, batch_size: int, workers: int, samples: int) -> float:
    import torch

    loader = torch.utils.data.DataLoader(stream, batch_size=None if stream.batched else batch_size,
                                         num_workers=workers)
    it = iter(loader)
    next(it)  # warm-up: worker start, shard load, kernel compile
    n, t0 = 0, time.perf_counter()
    for batch in it:
        n += int(batch["point_cloud"].shape[0])
        if n >= samples:
            break
    return n / (time.perf_counter() - t0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=8192, help="samples timed per measurement")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2, help="DataLoader workers of the second measurement")
    parser.add_argument("--chunk", type=int, default=256, help="samples built together inside a worker")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "loader.json"))
    parser.add_argument("--data", default=None, help="existing dataset to read (default: a synthetic one)")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from training.stream import TrajectoryStream
    from training.synthetic import write_synthetic_dataset

    tmp = None
    path = args.data
    if path is None:
        tmp = tempfile.TemporaryDirectory()
        path = write_synthetic_dataset(os.path.join(tmp.name, "ds"), shards=4, scenes_per_shard=16,
                                       problems_per_scene=8, seed=0, max_cuboids=24, max_cylinders=8)
    rows = []
    for fast, batched in ((True, True), (True, False), (False, True)):
        for workers in (0, args.workers):
            stream = TrajectoryStream(path, batch_size=args.batch_size, chunk=args.chunk, seed=1, batched=batched)
            stream.sampler.fast = fast
            rate = _measure(stream, args.batch_size, workers, args.samples)
            rows.append({"path": "numba" if fast else "numpy", "yields": "batches" if batched else "items",
                         "workers": workers, "processes": max(1, workers), "samples_per_s": rate,
                         "samples_per_s_per_process": rate / max(1, workers)})
    result = {
        "bench": "loader",
        "machine": f"{platform.machine()} {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end",
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "batch_size": args.batch_size,
        "chunk": args.chunk,
        "points_per_sample": 6272,
        "rows": rows,
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"Loader throughput (fresh 6272-point samples, batch {args.batch_size}); {result['machine']}\n")
    print("| point path | stream yields | DataLoader workers | samples/s | samples/s per worker process |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['path']} | {r['yields']} | {r['workers']} | {r['samples_per_s']:.0f} | "
              f"{r['samples_per_s_per_process']:.0f} |")
    print(f"\nwritten to {args.out}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
