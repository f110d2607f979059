"""Loader throughput: fresh full MπNets samples (6272-point clouds) per second.

Builds a synthetic dataset in the real format (training.synthetic, scenes of up to 24 cuboids and
8 cylinders), then measures TrajectoryStream samples/s in the steady state (after every worker
delivered its first batch; that start-up time is reported apart), with the CPU time of the main
process and of the workers per sample (from /proc: a figure that a loaded machine disturbs less
than wall time; "samples per CPU-second" is the per-core rate), each batch read once in the main
process as training would (--no-touch: not read),
  * in-process, one core (torch and BLAS limited to 1 thread, DataLoader num_workers=0), and
  * through a DataLoader with --workers worker processes (default 2),
for the compiled (numba) and the numpy point-cloud paths, with the stream yielding items (collated
by the DataLoader) or whole batches (``batched=True``, what the trainer uses). Writes bench/results/loader.json and prints a markdown table.

    .venv/bin/python bench/loader.py [--samples 8192] [--batch-size 64] [--workers 2] [--allocation reference|area]

The target figure (issue 10) is the first row: numba, batches, in-process, samples per CPU-second.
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


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _measure(stream, batch_size: int, workers: int, samples: int, touch: bool) -> dict:
    """Steady-state rate after every worker delivered a batch, with the CPU time of each process."""
    import torch

    loader = torch.utils.data.DataLoader(stream, batch_size=None if stream.batched else batch_size,
                                         num_workers=workers)
    t_start = time.perf_counter()
    it = iter(loader)
    for _ in range(max(1, workers)):  # warm-up: worker start, shard load, kernel compile
        next(it)
    startup = time.perf_counter() - t_start
    pids = [w.pid for w in getattr(it, "_workers", [])]
    cpu0 = [_cpu_s(p) for p in pids]
    load0 = os.getloadavg()[0]
    main0, n, t0 = time.process_time(), 0, time.perf_counter()
    for batch in it:
        if touch:  # read every value once, as a training step would
            for v in batch.values():
                v.sum()
        n += int(batch["point_cloud"].shape[0])
        if n >= samples:
            break
    wall, main_cpu = time.perf_counter() - t0, time.process_time() - main0
    worker_cpu = sum(_cpu_s(p) - c for p, c in zip(pids, cpu0))
    del it
    return {"samples_per_s": n / wall, "main_cpu_us_per_sample": 1e6 * main_cpu / n,
            "worker_cpu_us_per_sample": 1e6 * worker_cpu / n,
            "samples_per_cpu_s": n / max(main_cpu + worker_cpu, 1e-9), "first_batches_s": startup,
            "load_avg_1min": [load0, os.getloadavg()[0]]}


def _buffer_costs(nbytes: int, reps: int = 30) -> dict:
    """CPU ms to get and fill one batch-sized buffer: reused process memory vs a fresh shared-memory
    segment (what every batch a DataLoader worker sends needs; the kernel must supply new pages)."""
    import torch

    src = torch.rand(nbytes // 4)

    def heap():
        torch.empty(nbytes, dtype=torch.uint8).view(torch.float32).copy_(src)

    def shared():
        buf = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(nbytes))
        buf.view(torch.float32).copy_(src)

    out = {}
    for name, fn in (("reused_heap_ms", heap), ("fresh_shared_ms", shared)):
        fn()
        t0 = time.process_time()
        for _ in range(reps):
            fn()
        out[name] = 1e3 * (time.process_time() - t0) / reps
    return out


def _print_table(result: dict) -> None:
    """The result as a markdown table on stdout."""
    buffers = result["batch_buffer"]
    print(f"Loader throughput (fresh 6272-point samples, batch {result['batch_size']}); {result['machine']}\n")
    print("| point path | stream yields | DataLoader workers | samples/s (wall) | main CPU µs/sample | "
          "worker CPU µs/sample | samples per CPU-second | first batch of every worker [s] | load (start, end) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['path']} | {r['yields']} | {r['workers']} | {r['samples_per_s']:.0f} | "
              f"{r['main_cpu_us_per_sample']:.0f} | {r['worker_cpu_us_per_sample']:.0f} | {r['samples_per_cpu_s']:.0f} | "
              f"{r['first_batches_s']:.2f} | {r['load_avg_1min'][0]:.2f}, {r['load_avg_1min'][1]:.2f} |")
    print(f"\nOne {buffers['bytes'] / 1e6:.1f} MB batch buffer, CPU ms to get and fill it: reused process memory "
          f"{buffers['reused_heap_ms']:.2f}, a fresh shared-memory segment (per worker batch) {buffers['fresh_shared_ms']:.2f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=8192, help="samples timed per measurement")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2, help="DataLoader workers of the second measurement")
    parser.add_argument("--chunk", type=int, default=256, help="samples built together inside a worker")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "loader.json"))
    parser.add_argument("--data", default=None, help="existing dataset to read (default: a synthetic one)")
    parser.add_argument("--no-touch", action="store_true", help="do not read the batches in the main process")
    parser.add_argument("--allocation", default="reference", choices=("reference", "area"),
                        help="obstacle-point allocation (training.pointcloud.OBSTACLE_ALLOCATIONS)")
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
            stream = TrajectoryStream(path, batch_size=args.batch_size, chunk=args.chunk, seed=1, batched=batched,
                                      obstacle_allocation=args.allocation)
            stream.sampler.fast = fast
            got = _measure(stream, args.batch_size, workers, args.samples, not args.no_touch)
            rows.append({"path": "numba" if fast else "numpy", "yields": "batches" if batched else "items",
                         "workers": workers, **got})
    batch_bytes = args.batch_size * 6272 * 4 * 4
    buffers = _buffer_costs(batch_bytes)
    result = {
        "bench": "loader",
        "batch_buffer": {"bytes": batch_bytes, **buffers},
        "machine": f"{platform.machine()} {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end",
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "batch_size": args.batch_size,
        "chunk": args.chunk,
        "obstacle_allocation": args.allocation,
        "points_per_sample": 6272,
        "rows": rows,
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    _print_table(result)
    print(f"\nwritten to {args.out}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
