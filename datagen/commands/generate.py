"""`mpigen generate`: run a generation job on Ray (no arguments: the demo job).

With no arguments it runs the small demo job (datagen.config.demo_config(): a handful of problems
of every scene type with both experts) on an in-process local Ray, written to ./data/demo, and
ends with the stats table; run again, it finds the demo committed and only prints the table.
"""

from __future__ import annotations

import argparse

from datagen.config import EXPERT_CHOICES

#: `mpigen generate` leaves through os._exit once `run` returned (mpigen.cli): the job's shards are
#: committed or removed, its index written and its lease released by then, so the interpreter's
#: teardown of Ray, pyarrow and zarr (≈ 0.15 s, every core idle) would finish nothing.
EXIT_WITHOUT_TEARDOWN = True

#: The flags of `mpigen generate` (the cluster manifests are tested against these).
FLAGS = ("--config", "--num-problems", "--expert", "--out", "--seed", "--address", "--resume", "--no-progress",
         "--summary-json", "--dashboard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="job config YAML (default: the demo job)")
    parser.add_argument("--num-problems", type=int, metavar="N", help="target number of attempted problems")
    parser.add_argument("--expert", choices=EXPERT_CHOICES, help="which expert(s) to run")
    parser.add_argument("--out", metavar="PATH_OR_URL", help="dataset directory or fsspec URL (s3://, gs://, file://)")
    parser.add_argument("--seed", type=int, metavar="N", help="job seed")
    parser.add_argument("--address", metavar="RAY_ADDRESS",
                        help="join a running Ray cluster ('auto', 'ray://host:10001', 'host:6379'); "
                             "default: an in-process local Ray on 127.0.0.1")
    parser.add_argument("--resume", action="store_true", help="continue a killed job on the same --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dashboard", action="store_true",
                        help="start Ray's dashboard with the in-process local Ray (127.0.0.1:8265; sets "
                             "ray.include_dashboard; a cluster joined with --address has its own)")
    parser.add_argument("--summary-json", metavar="FILE",
                        help="also write the job summary (counts, first commit, phase timings) as JSON to FILE")


def _is_demo(args: argparse.Namespace) -> bool:
    return all(getattr(args, k) in (None, False) for k in ("config", "num_problems", "expert", "out", "seed",
                                                           "resume"))


def build_config(args: argparse.Namespace):
    """The JobConfig the flags describe (validated; nothing is written); `--dashboard` turns
    `ray.include_dashboard` on (runtime only: not part of the dataset's identity)."""
    cfg = _flag_config(args)
    if getattr(args, "dashboard", False) and not cfg.ray.include_dashboard:
        import dataclasses

        cfg = cfg.replace(ray=dataclasses.replace(cfg.ray, include_dashboard=True))
    return cfg


def _flag_config(args: argparse.Namespace):
    """The JobConfig of --config (or the demo) with the content flags applied."""
    from datagen.config import demo_config, load_job_config

    overrides = {"num_problems": args.num_problems, "experts": args.expert, "output": args.out, "seed": args.seed}
    if args.config is None:
        from datagen.config import JobConfig, job_scenes_per_shard

        base = demo_config().to_dict()
        base.update({k: v for k, v in overrides.items() if v is not None})
        if args.num_problems is None:
            return JobConfig.from_mapping(base)
        base["num_scenes"] = None  # the demo scaled to N problems: shards sized from the job
        cfg = JobConfig.from_mapping(base)
        return cfg.replace(scenes_per_shard=job_scenes_per_shard(cfg.problems_per_scene, cfg.scenes_per_shard))
    if args.num_problems is not None:
        overrides["num_scenes"] = None
    cfg = load_job_config(args.config, {k: v for k, v in overrides.items() if k != "num_scenes"})
    if args.num_problems is not None and cfg.num_scenes is not None:
        cfg = cfg.replace(num_scenes=None)
    return cfg


def run(args: argparse.Namespace) -> int:
    from datagen.driver import run_job
    from datagen.runtime import check_address

    config = build_config(args)
    check_address(args.address)  # an unreachable cluster: one line, exit 2, before anything is written
    demo = _is_demo(args)
    summary = run_job(config, address=args.address, resume=args.resume or demo,
                      progress=not args.no_progress)
    print(f"generated {summary.shards_written} shards ({summary.shards_skipped} already committed), "
          f"{summary.problems} problems, {summary.accepted} accepted, {summary.timeouts} timeouts, "
          f"{summary.crashes} solver crashes, {summary.failed_scenes} failed scenes in {summary.wall_s:.1f} s "
          f"-> {summary.output}")
    if args.summary_json:
        import json
        from pathlib import Path

        Path(args.summary_json).write_text(json.dumps(summary.to_json(), indent=1))
    from datagen.stats import dataset_stats, format_report  # (after the job: its imports do not delay the start)

    print(format_report(dataset_stats(config.output, dict(config.storage_options) or None)))
    return 0
