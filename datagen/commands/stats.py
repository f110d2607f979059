"""`mpigen stats PATH [--json] [--plot FILE.png]`: statistics of a dataset's committed shards.

When the manifest records a checksum for index.parquet covering the committed shards, the file's
bytes are checked first: a damaged index (which would give wrong counts silently) stops the
command with one line and exit 1, pointing at `mpigen validate --repair`."""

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
    _check_index(args.path)
    stats = dataset_stats(args.path)
    print(json.dumps(stats, indent=1) if args.json else format_report(stats))
    if args.plot:
        plot_stats(args.path, args.plot)
    return 0


def _check_index(path: str) -> None:
    from schemas.layout import INDEX_PATH
    from schemas.reader import open_dataset
    from schemas.storage import digest

    from datagen.exceptions import DatagenError

    ds = open_dataset(path)
    m = ds.manifest
    if m.index_covers_shards() and ds.location.exists(INDEX_PATH):
        found = digest(ds.location.read_bytes(INDEX_PATH))
        if found != m.index.checksum:
            raise DatagenError(f"{ds.location.path(INDEX_PATH)} fails its checksum in the manifest (damaged); "
                               f"statistics from it would be wrong: run `mpigen validate {path} --repair`")
