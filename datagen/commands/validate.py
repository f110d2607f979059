"""`mpigen validate PATH [--repair]`: schema, manifest vs files, checksums (shards and
index.parquet), shapes, index vs rows, and a re-verification of a random sample of trajectories.
Every fault is one FAIL line. Exit 0 when valid, 1 when not, 2 when PATH is not a readable dataset
(or another job writes it and --repair was asked).

`--repair` regenerates the shards with findings from the job config in the manifest (shards are
pure functions of config, seed and shard; datagen.repair), rebuilds index.parquet, says what it
did, and validates again: exit 0 when the repaired dataset is valid."""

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
    parser.add_argument("--repair", action="store_true",
                        help="regenerate the shards that fail (and index.parquet) on Ray, then validate again")
    parser.add_argument("--address", metavar="RAY_ADDRESS", default=None,
                        help="with --repair: join this Ray cluster (default: an in-process local Ray on 127.0.0.1)")


def run(args: argparse.Namespace) -> int:
    from core.errors import UsageError

    from datagen.validate import format_report, validate_dataset

    if args.sample < 0:
        raise UsageError(f"--sample must be >= 0, got {args.sample}")
    if args.address is not None and not args.repair:
        raise UsageError("--address is only used with --repair")
    if args.repair:
        from datagen.runtime import check_address

        check_address(args.address)
    sample = None if args.all_trajectories else args.sample
    report = validate_dataset(args.path, sample=sample, seed=args.seed)
    print(json.dumps(report.to_dict(), indent=1) if args.json else format_report(report))
    if not args.repair or (report.ok and not report.warnings):
        return 0 if report.ok else 1
    return _repair(args, report, sample)


def _repair(args: argparse.Namespace, report, sample) -> int:
    import sys

    from schemas.reader import open_dataset

    from datagen.repair import repair_dataset
    from datagen.validate import damaged_shards, format_report, validate_dataset

    ds = open_dataset(args.path)
    reasons = damaged_shards(ds, report)
    other = [f for f in report.findings if not any(f in v for v in reasons.values())]
    print(f"repair: regenerating {len(reasons)} shard(s){': ' + ', '.join(sorted(reasons)) if reasons else ''}"
          f" and rebuilding index.parquet", file=sys.stderr, flush=True)
    summary = repair_dataset(args.path, reasons, address=args.address, progress=False)
    print(f"repair: regenerated {summary.shards_written} shard(s), {summary.problems} problems; "
          f"index.parquet rewritten with its checksum"
          + (f"; {len(other)} finding(s) outside any shard were addressed by the rebuild" if other else ""),
          file=sys.stderr, flush=True)
    again = validate_dataset(args.path, sample=sample, seed=args.seed)
    print(json.dumps(again.to_dict(), indent=1) if args.json else format_report(again))
    return 0 if again.ok else 1
