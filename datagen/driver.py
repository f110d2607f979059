"""The job driver: plans, runs work on warm solver actors with back-pressure, commits shards.

The driver never plans motions and never imports OMPL: Ray solver actors do (through their warm
solver child processes, datagen.tasks.SolverActor). It sizes tasks from the job
(datagen.plan.pairs_per_task), keeps at most `max_in_flight` tasks outstanding (two per actor by
default: one running, one queued behind it, so an actor never idles between tasks) and only the
results of shards still being filled, writes each shard as soon as its last work item arrives, and
commits it to the manifest (schemas.writer). A task whose actor died is redone by another actor
(its result is a pure function of (config, work items), and a lost task never returned one, so
nothing counts twice). Shards already committed are skipped, so `--resume` after a kill redoes
exactly the missing shards and the result equals an uninterrupted run.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass, field

from schemas.writer import DatasetWriter

from datagen.assemble import assemble_shard, merge_scene_parts
from datagen.config import JobConfig
from datagen.exceptions import DatagenError
from datagen.lease import holds_writer_lease
from datagen.plan import ShardPlan, job_plan, pairs_per_task, work_items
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
    scene_rebuilds: int = 0  # scene builds redone on a fresh solver process after it died
    task_retries: int = 0  # tasks redone on another solver actor after theirs died
    wall_s: float = 0.0
    first_commit_s: float | None = None  # seconds from the first task submitted to the first commit
    dashboard_url: str | None = None
    removed: list[str] = field(default_factory=list)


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
    writer = DatasetWriter(config.output, job=config.to_dict(content_only=True), resume=resume,
                           storage_options=dict(config.storage_options) or None)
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
            _run_tasks(ray, config, todo, writer, summary, plan, progress, log)
        finally:
            shutdown_ray(ray)
    writer.start()
    writer.write_index()
    summary.wall_s = time.monotonic() - t0
    return summary


def _num_workers(ray, config: JobConfig) -> int:
    """Solver actors of the job: ray.num_workers, else the cluster's CPUs / cpus_per_task."""
    if config.ray.num_workers is not None:
        return config.ray.num_workers
    cpus = float(ray.cluster_resources().get("CPU", 1))
    return max(1, int(cpus / config.ray.cpus_per_task))


def _task_error(ray, exc: Exception, items: list, shard_id: str, config: JobConfig, tries: int) -> DatagenError:
    """The one-line DatagenError for a task that failed for good, saying what happened."""
    scenes = sorted({it[0] for it in items})
    first = (str(exc).strip().splitlines() or [""])[-1]
    if isinstance(exc, ray.exceptions.RayTaskError):  # the task itself raised (never retried: a bug)
        cause = getattr(exc, "cause", None)
        what = f"raised {type(cause).__name__ if cause is not None else 'an error'}: {cause if cause is not None else first}"
    else:  # its actor (worker process or node) died on every try
        what = (f"lost its solver actor on all {tries} tries (ray.max_retries = {config.ray.max_retries}): "
                f"{type(exc).__name__}: {first}")
    return DatagenError(f"task for scenes {scenes} (shard {shard_id}) {what}; committed shards are kept: "
                        f"rerun with --resume")


class _ActorPool:
    """Solver actors, each used only once it answered its first call (so work never waits on an
    actor that cannot be placed, e.g. after its node died), replaced when it dies."""

    def __init__(self, ray, actor_cls, job: dict, size: int):
        self.ray, self.actor_cls, self.job = ray, actor_cls, job
        self.actors: list = [None] * size
        self.ready = [False] * size
        self.load = [0] * size
        self.pings: dict = {}  # ObjectRef of an actor's first call -> its slot
        self.replaced = 0
        for i in range(size):
            self._create(i)

    def _create(self, i: int) -> None:
        self.actors[i] = self.actor_cls.remote(self.job)
        self.ready[i] = False
        self.pings[self.actors[i].stats.remote()] = i

    def replace(self, i: int, actor) -> None:
        """The actor in slot i died: kill it for good (no Ray restart) and start a fresh one."""
        if self.actors[i] is not actor:
            return  # already replaced (another of its tasks reported first)
        self.ray.kill(actor, no_restart=True)
        self.replaced += 1
        self._create(i)

    def on_ping(self, ref) -> None:
        i = self.pings.pop(ref)
        try:
            self.ray.get(ref)
            self.ready[i] = True
        except self.ray.exceptions.RayError:
            self.replace(i, self.actors[i])

    def pick(self, depth: int) -> int | None:
        """The ready actor with the fewest tasks (None if every ready one has `depth`)."""
        slots = [i for i in range(len(self.actors)) if self.ready[i] and self.load[i] < depth]
        return min(slots, key=self.load.__getitem__) if slots else None

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)


def _run_tasks(ray, config: JobConfig, todo: list[ShardPlan], writer: DatasetWriter, summary: JobSummary,
               plan: list[ShardPlan], progress: bool, log=None) -> None:
    """Run the todo shards' work items on a pool of warm solver actors and commit each shard as its
    last work item arrives.

    Fault tolerance is the driver's: a task whose actor died (worker process, node, or its result
    object lost) goes back to the front of the queue for another actor, at most ray.max_retries
    times; the dead actor is replaced by a fresh one. A task that raised is a bug and ends the job.
    """
    from datagen.tasks import SolverActor

    log = log or (lambda msg: None)
    job = config.to_dict()
    workers = _num_workers(ray, config)
    actor_cls = ray.remote(SolverActor).options(num_cpus=config.ray.cpus_per_task, max_restarts=0,
                                                max_task_retries=0)
    pool = _ActorPool(ray, actor_cls, job, workers)
    max_in_flight = config.ray.max_in_flight or 2 * workers
    depth = max(1, -(-max_in_flight // workers))
    pps = config.pairs_per_scene
    num_scenes = sum(len(p.scene_indices) for p in todo)
    per_task = config.ray.pairs_per_task or pairs_per_task(num_scenes, pps, workers)
    step = config.ray.scenes_per_task if per_task >= pps else 1
    work: deque = deque()
    pending: dict[str, set[tuple[int, int]]] = {}  # per shard: (scene, pair_lo) of items not yet back
    for p in todo:
        items = work_items(p.scene_indices, pps, min(per_task, pps))
        pending[p.shard_id] = {(it[0], it[1]) for it in items}
        for k in range(0, len(items), step):
            work.append((p, tuple(items[k:k + step]), 1))
    parts: dict[str, dict[int, list[dict]]] = {p.shard_id: {} for p in todo}
    by_id = {p.shard_id: p for p in todo}
    in_flight: dict = {}
    total = config.total_scenes * config.problems_per_scene
    done_before = sum(s.num_problems for s in writer.manifest.shards)
    bar = _Progress(max(total, done_before), done_before, progress)
    t0 = time.monotonic()
    try:
        while work or in_flight:
            while work and len(in_flight) < max_in_flight:
                a = pool.pick(depth)
                if a is None:
                    break
                shard_plan, items, tries = work.popleft()
                pool.load[a] += 1
                ref = pool.actors[a].solve.remote([tuple(it) for it in items])
                in_flight[ref] = (a, pool.actors[a], shard_plan, items, tries)
            ready, _ = ray.wait(list(in_flight) + list(pool.pings), num_returns=1, timeout=1.0)
            for ref in ready:
                if ref in pool.pings:
                    pool.on_ping(ref)
                    continue
                a, actor, shard_plan, items, tries = in_flight.pop(ref)
                shard_id = shard_plan.shard_id
                if pool.actors[a] is actor:
                    pool.load[a] -= 1
                try:
                    item_results = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise _task_error(ray, exc, list(items), shard_id, config, tries) from exc
                except ray.exceptions.RayError as exc:  # the actor died: the task goes to another
                    if tries > config.ray.max_retries:
                        raise _task_error(ray, exc, list(items), shard_id, config, tries) from exc
                    if pool.actors[a] is actor:
                        pool.replace(a, actor)
                        pool.load[a] = 0
                    summary.task_retries += 1
                    log(f"a solver actor died ({type(exc).__name__}); its task for scenes "
                        f"{sorted({it[0] for it in items})} goes to another (try {tries + 1} of "
                        f"{config.ray.max_retries + 1})")
                    work.appendleft((shard_plan, items, tries + 1))
                    continue
                problems = accepted = 0
                for r in item_results:
                    parts[shard_id].setdefault(r["scene_index"], []).append(r)
                    pending[shard_id].discard((r["scene_index"], r.get("pair_lo", 0)))
                    problems += len(r["rows"])
                    accepted += sum(1 for row in r["rows"] if row["accepted"])
                    summary.timeouts += r.get("timeouts", 0)
                    summary.crashes += r.get("crashes", 0)
                    summary.scene_rebuilds += r.get("scene_rebuilds", 0)
                    if r.get("scene_rebuilds"):
                        log(f"scene {r['scene_index']}: its solver process died while building it "
                            f"{r['scene_rebuilds']} time(s); rebuilt on a fresh one"
                            + ("" if r["ok"] else f", then gave up ({r.get('reason')})"))
                summary.problems += problems
                summary.accepted += accepted
                bar.update(problems, accepted)
                if not pending[shard_id]:
                    results = {i: merge_scene_parts(ps, job) for i, ps in parts.pop(shard_id).items()}
                    summary.failed_scenes += sum(1 for r in results.values() if not r["ok"])
                    writer.write_shard(assemble_shard(by_id[shard_id], results))
                    if summary.first_commit_s is None:
                        summary.first_commit_s = time.monotonic() - t0
                    summary.shards_written += 1
                    del pending[shard_id]
    finally:
        bar.close()
        pool.close()
