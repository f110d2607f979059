"""`mpigen validate PATH`: schema, manifest vs files, checksums, shapes, index vs rows, and a
re-verification of a random sample of trajectories. Exit 0 when valid, 1 when not, 2 when PATH
is not a readable dataset."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", help="dataset directory or fsspec URL")
    parser.add_argument("--sample", type=int, default=8, metavar="N",
                        help="trajectories to re-verify with the collision ensemble (default 8; 0: none)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the re-verification sample")
    parser.add_argument("--all", action="store_true", dest="all_trajectories",
                        help="re-verify every accepted trajectory (overrides --sample)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    from mpigen.errors import UsageError

    from datagen.validate import format_report, validate_dataset

    if args.sample < 0:
        raise UsageError(f"--sample must be >= 0, got {args.sample}")
    sample = None if args.all_trajectories else args.sample
    report = validate_dataset(args.path, sample=sample, seed=args.seed)
    print(json.dumps(report.to_dict(), indent=1) if args.json else format_report(report))
    return 0 if report.ok else 1
