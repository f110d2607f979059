"""The job driver: plans, submits Ray tasks with back-pressure, commits shards, reports progress.

The driver never plans motions and never imports OMPL: Ray workers do (through their solver
child processes). It keeps at most `max_in_flight` tasks outstanding and only the results of
shards still being filled, writes each shard as soon as its last scene arrives, and commits it to
the manifest (schemas.writer). Shards already committed are skipped, so `--resume` after a kill
redoes exactly the missing shards; since tasks are pure functions of (config, scene indices), the
result equals an uninterrupted run.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass, field

from schemas.writer import DatasetWriter

from datagen.assemble import assemble_shard
from datagen.config import JobConfig
from datagen.exceptions import DatagenError
from datagen.lease import holds_writer_lease
from datagen.plan import ShardPlan, job_plan
from datagen.repair import uncommit_damaged_shards
from datagen.runtime import init_ray, shutdown_ray


@dataclass
class JobSummary:
    """What a job did (this run only, plus the committed totals)."""

    output: str
    shards_planned: int
    shards_skipped: int
    shards_written: int = 0
    problems: int = 0
    accepted: int = 0
    timeouts: int = 0
    crashes: int = 0
    failed_scenes: int = 0
    wall_s: float = 0.0
    dashboard_url: str | None = None
    removed: list[str] = field(default_factory=list)


_init_ray = init_ray  # the former name (datagen/runtime.py now holds the ray.init code)


class _Progress:
    """tqdm bar: problems done, acceptance, trajectories/s, ETA."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = None
        self.t0 = time.monotonic()
        self.accepted = 0
        self.problems = 0
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="problem", file=sys.stderr, dynamic_ncols=True,
                            smoothing=0.1)

    def update(self, problems: int, accepted: int) -> None:
        self.problems += problems
        self.accepted += accepted
        if self.bar is not None:
            rate = self.accepted / max(1e-9, time.monotonic() - self.t0)
            acc = 100.0 * self.accepted / max(1, self.problems)
            self.bar.set_postfix_str(f"accepted {acc:.0f}%, {rate:.2f} traj/s", refresh=False)
            self.bar.update(problems)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.total = max(self.bar.n, 1)  # scenes may yield fewer pairs than planned
            self.bar.refresh()
            self.bar.close()


@holds_writer_lease
def run_job(config: JobConfig, *, address: str | None = None, resume: bool = False, progress: bool = True,
            log=None) -> JobSummary:
    """Run (or resume) a job to completion.

    Args:
        config: the validated job config.
        address: Ray cluster address ("auto", "ray://host:10001", "127.0.0.1:6379"); None starts
            an in-process local Ray bound to 127.0.0.1.
        resume: continue a dataset with committed shards (same content config).
        progress: show the progress bar.
        log: callable for one-line messages (default: print to stderr).

    Raises:
        DatasetExistsError: the output holds a dataset and resume is False (nothing is written).
        DatagenError: a task failed beyond its retries.
    """
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    if resume:
        uncommit_damaged_shards(config, log)  # a committed shard failing its checksums is regenerated
    plan = job_plan(config)
    writer = DatasetWriter(config.output, job=config.to_dict(content_only=True), resume=resume)
    committed = writer.committed()
    todo = [p for p in plan if p.shard_id not in committed]
    summary = JobSummary(output=config.output, shards_planned=len(plan), shards_skipped=len(plan) - len(todo),
                         removed=list(writer.removed))
    if summary.removed:
        log(f"removed {len(summary.removed)} uncommitted leftovers of an earlier run")
    if summary.shards_skipped:
        log(f"resuming: {summary.shards_skipped} of {len(plan)} shards already committed")
    if todo:
        ray, url = init_ray(config, address)  # before anything is written: a bad address writes nothing
        summary.dashboard_url = url
        if url:
            log(f"Ray dashboard: {url}")
        try:
            writer.start()
            _run_tasks(ray, config, todo, writer, summary, plan, progress)
        finally:
            shutdown_ray(ray)
    writer.start()
    writer.write_index()
    summary.wall_s = time.monotonic() - t0
    return summary


def _run_tasks(ray, config: JobConfig, todo: list[ShardPlan], writer: DatasetWriter, summary: JobSummary,
               plan: list[ShardPlan], progress: bool) -> None:
    from datagen.tasks import solve_scenes

    remote = ray.remote(solve_scenes).options(num_cpus=config.ray.cpus_per_task,
                                              max_retries=config.ray.max_retries, retry_exceptions=False)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    max_in_flight = config.ray.max_in_flight or max(2, int(cpus / config.ray.cpus_per_task) + 2)
    job = config.to_dict()
    job_ref = ray.put(job)
    step = config.ray.scenes_per_task
    work = deque((p, p.scene_indices[k:k + step]) for p in todo for k in range(0, len(p.scene_indices), step))
    pending_scenes = {p.shard_id: set(p.scene_indices) for p in todo}
    results: dict[str, dict[int, dict]] = {p.shard_id: {} for p in todo}
    by_id = {p.shard_id: p for p in todo}
    in_flight: dict = {}
    total = config.total_scenes * config.problems_per_scene
    done_before = sum(s.num_problems for s in writer.manifest.shards)
    bar = _Progress(max(total, done_before), done_before, progress)
    try:
        while work or in_flight:
            while work and len(in_flight) < max_in_flight:
                shard_plan, scenes = work.popleft()
                in_flight[remote.remote(job_ref, list(scenes))] = (shard_plan.shard_id, scenes)
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                shard_id, scenes = in_flight.pop(ref)
                try:
                    scene_results = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    raise DatagenError(
                        f"task for scenes {list(scenes)} (shard {shard_id}) failed after "
                        f"{config.ray.max_retries} retries: {type(exc).__name__}: {str(exc).splitlines()[0]}; "
                        f"committed shards are kept: rerun with --resume") from exc
                problems = accepted = 0
                for r in scene_results:
                    results[shard_id][r["scene_index"]] = r
                    pending_scenes[shard_id].discard(r["scene_index"])
                    problems += len(r["rows"])
                    accepted += sum(1 for row in r["rows"] if row["accepted"])
                    summary.timeouts += r.get("timeouts", 0)
                    summary.crashes += r.get("crashes", 0)
                    summary.failed_scenes += 0 if r["ok"] else 1
                summary.problems += problems
                summary.accepted += accepted
                bar.update(problems, accepted)
                if not pending_scenes[shard_id]:
                    data = assemble_shard(by_id[shard_id], results.pop(shard_id))
                    writer.write_shard(data)
                    summary.shards_written += 1
                    del pending_scenes[shard_id]
    finally:
        bar.close()
