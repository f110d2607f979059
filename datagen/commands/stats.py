"""`mpigen stats PATH [--json] [--plot FILE.png]`: statistics of a dataset's committed shards."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", help="dataset directory or fsspec URL")
    parser.add_argument("--json", action="store_true", help="print JSON instead of the table")
    parser.add_argument("--plot", metavar="FILE.png", help="also write histograms to this PNG")


def run(args: argparse.Namespace) -> int:
    from core.errors import UsageError

    from datagen.stats import dataset_stats, format_report, plot_stats

    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UsageError(f"--plot must name a .png file, got {args.plot!r}")
    stats = dataset_stats(args.path)
    print(json.dumps(stats, indent=1) if args.json else format_report(stats))
    if args.plot:
        plot_stats(args.path, args.plot)
    return 0
