"""`mpigen warmup`: compile the solver's numba kernels into numba's cache before the first job.

Run it once after installing (`make` does; on a cluster, in every node's setup commands): the first
`mpigen generate` then loads the kernels instead of compiling them in every solver process, and
commits its first trajectory in seconds (datagen.warmup). It builds one scene of every entry of the
job's mix and solves one pair of each with every expert, in this process; nothing is written but
numba's cache. Run again, it only loads (its line says "0 compiled").
"""

from __future__ import annotations

import argparse

from datagen.config import EXPERT_CHOICES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="job config YAML whose mix and experts to warm "
                                                         "(default: the demo job's, every scene type)")
    parser.add_argument("--expert", choices=EXPERT_CHOICES, help="which expert(s) to warm")


def run(args: argparse.Namespace) -> int:
    from datagen.config import demo_config, load_job_config
    from datagen.warmup import SCENE_TRIES, warm_solver

    overrides = {"experts": args.expert} if args.expert else None
    if args.config:
        config = load_job_config(args.config, overrides)  # a bad file: one line, exit 2
    else:
        config = demo_config().replace(**(overrides or {}))
    report = warm_solver(config)
    k = report.kernels
    print(f"warmed {len(report.entries)} scene entries x {len(report.experts)} experts "
          f"({', '.join(report.experts)}) in {report.seconds:.1f} s: {k.kernels} numba kernels, "
          f"{k.compiled} signatures compiled, {k.loaded} loaded from the cache")
    if report.missed:
        print(f"no scene built for {', '.join(report.missed)} ({SCENE_TRIES} scenes each, all rejected); "
              "their kernels compile on first use")
    return 0
