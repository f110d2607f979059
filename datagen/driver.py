"""The job driver: shards the job, runs work on warm solver actors with back-pressure, commits shards.

The driver never plans motions and never imports OMPL: Ray solver actors do (through their warm
solver child processes, datagen.tasks.SolverActor). It sizes tasks from the job
(datagen.sharding.pairs_per_task), keeps at most `max_in_flight` tasks outstanding (two per actor by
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
import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from datagen.config import JobConfig
from datagen.exceptions import DatagenError
from datagen.lease import holds_writer_lease
from datagen.sharding import ShardAssignment, job_shards, pairs_per_task, scene_mix_entry, tail_pairs, work_items
from datagen.tail import TaskCosts, longest_first, tail_depth
from datagen.runtime import init_ray, shutdown_ray

if TYPE_CHECKING:
    from schemas.writer import DatasetWriter

# The shard writer (zarr, pyarrow.compute), datagen.assemble and datagen.repair are imported in the
# functions that use them: run_job spawns the local solver's child first, so that child starts its
# ≈ 1 s warm-up while the driver imports them (≈ 0.2 s) and starts Ray.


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
    task_splits: int = 0  # queued tasks cut in two as the queue drained (ray.split_tail)
    longest_first: int = 0  # tasks handed out ahead of queue order, longest predicted first (datagen.tail)
    local_tasks: int = 0  # tasks the driver's local solver did (ray.local_solver)
    forked_solvers: int = 0  # solver processes forked warm from the job's zygote (ray.solver_zygote)
                             # by the local solver and the actors as they started (not counting restarts)
    resolved_ranges: int = 0  # queued pair ranges answered without running (driver._resolve_known)
    wall_s: float = 0.0
    first_commit_s: float | None = None  # seconds from run_job's start to the first commit
    dashboard_url: str | None = None
    removed: list[str] = field(default_factory=list)
    #: where the wall time went (seconds; see docs/benchmarks.md): setup_s (writer, sharding),
    #: ray_start_s, first_actor_ready_s / all_actors_ready_s (after the pool was created; absent
    #: when no actor was ready before the job ended, the local solver having done every task), the
    #: actors' scene_build_s / solve_s (summed over actors), the driver's assemble_s, write_s
    #: (shard writes + commits) and index_s, tail_idle_s (actor-seconds idle after the queue ran dry),
    #: local_solve_s (the local solver's tasks, wall; its scene builds and solves are in
    #: scene_build_s / solve_s too), scene_build_cpu_s / solve_cpu_s (the solver children's CPU
    #: seconds in scene builds, rejected ones included / solves), shared_checker_cpu_s (the build CPU of the candidates'
    #: checkers the experts reused, datagen.solver), shutdown_s (Ray's shutdown), zygote_warmup_s
    #: (the solver zygote's warm-up, datagen.zygote, when it had one)
    phases: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict:
        """The summary as JSON values (`mpigen generate --summary-json`)."""
        return dataclasses.asdict(self)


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
    from datagen.local_solver import start_local_solver
    from datagen.zygote import start_zygote

    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t0 = time.monotonic()
    # a fresh job solves every shard: its solver zygote and local solver (if any) are spawned
    # before anything else (a resumed one's once its missing shards are known), and closed however
    # the job ends
    zygote = None if resume else start_zygote(config, address)
    local = None if resume else start_local_solver(config, address, zygote)
    try:
        from schemas.writer import DatasetWriter

        if resume:
            from datagen.repair import uncommit_damaged_shards

            config = _dataset_layout(config, log)
            uncommit_damaged_shards(config, log)  # a committed shard failing its checksums is regenerated
        shards = job_shards(config)
        writer = DatasetWriter(config.output, job=config.to_dict(content_only=True), resume=resume,
                               storage_options=dict(config.storage_options) or None)
        committed = writer.committed()
        todo = [p for p in shards if p.shard_id not in committed]
        summary = JobSummary(output=config.output, shards_planned=len(shards),
                             shards_skipped=len(shards) - len(todo), removed=list(writer.removed))
        if summary.removed:
            log(f"removed {len(summary.removed)} uncommitted leftovers of an earlier run")
        if summary.shards_skipped:
            log(f"resuming: {summary.shards_skipped} of {len(shards)} shards already committed")
        summary.phases["setup_s"] = time.monotonic() - t0
        if todo:
            if local is None:
                zygote = start_zygote(config, address)
                local = start_local_solver(config, address, zygote)
            _run_on_ray(config, address, todo, writer, summary, progress, log, t0, local, zygote)
    finally:
        if zygote is not None:  # first: a local solver still waiting for it to warm up stops waiting
            zygote.close()
            if zygote.ready_s is not None:
                summary.phases["zygote_warmup_s"] = zygote.ready_s
        if local is not None:
            local.close()
    writer.start()
    t_index = time.monotonic()
    writer.write_index()
    summary.phases["index_s"] = time.monotonic() - t_index
    summary.wall_s = time.monotonic() - t0
    return summary


def _run_on_ray(config: JobConfig, address: str | None, todo: list[ShardAssignment], writer: DatasetWriter,
                summary: JobSummary, progress: bool, log, t0: float, local=None, zygote=None) -> None:
    """Start (or join) Ray, run the todo shards' tasks, shut Ray down. `local`: the driver's local
    solver (local clusters only, datagen.local_solver), spawned before and given its first tasks
    here, so it warms up and starts solving while Ray starts. `zygote`: the job's solver zygote
    (local clusters only, datagen.zygote): the actors fork their solvers from it."""
    from datagen.local_solver import local_workers

    work = None
    if local is not None:  # the queue is sized for the local cluster's workers (checked once it is up)
        workers = local_workers(config)
        work = _queue_work(config, todo, workers)
        _feed_local(work, local, config, workers, summary)
    try:
        t_ray = time.monotonic()
        ray, url = init_ray(config, address)  # before anything is written: a bad address writes nothing
        summary.phases["ray_start_s"] = time.monotonic() - t_ray
        summary.dashboard_url = url
        if url:
            log(f"Ray dashboard: {url}")
        try:
            writer.start()
            _run_tasks(ray, config, todo, writer, summary, progress, log, t0, local, work,
                       zygote=None if zygote is None else zygote.path)
        finally:
            t_down = time.monotonic()
            shutdown_ray(ray)
            summary.phases["shutdown_s"] = time.monotonic() - t_down
    finally:
        if local is not None:
            local.close()


def _dataset_layout(config: JobConfig, log) -> JobConfig:
    """`config` with the shard layout of the dataset it resumes, so --resume redoes exactly its
    missing shards: the manifest's `scenes_per_shard` (a `--num-problems` job's shard size is
    derived from the job, datagen.config.job_scenes_per_shard, and was 4 scenes before) and
    `first_shard_scenes` (0 for a dataset begun before that field existed: its job lacks it).
    The layout only groups scenes into shards, so the resumed dataset equals an uninterrupted run
    with the dataset's layout. `config` unchanged when nothing is committed yet."""
    from schemas.layout import MANIFEST_PATH
    from schemas.manifest import Manifest
    from schemas.storage import Location

    loc = Location(config.output, dict(config.storage_options) or None)
    if not loc.exists(MANIFEST_PATH):
        return config
    manifest = Manifest.loads(loc.read_bytes(MANIFEST_PATH), where=loc.path(MANIFEST_PATH))
    if not manifest.shards:
        return config
    layout = {"first_shard_scenes": manifest.job.get("first_shard_scenes", 0),
              "scenes_per_shard": manifest.job.get("scenes_per_shard", config.scenes_per_shard)}
    changed = {k: v for k, v in layout.items() if isinstance(v, int) and v != getattr(config, k)}
    if not changed:
        return config
    log("resuming: keeping the dataset's shard layout (" + ", ".join(f"{k} = {v}" for k, v in changed.items()) + ")")
    return config.replace(**changed)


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

    def __init__(self, ray, actor_cls, job: dict, size: int, zygote: str | None = None):
        self.ray, self.actor_cls, self.job, self.zygote = ray, actor_cls, job, zygote
        self.actors: list = [None] * size
        self.ready = [False] * size
        self.load = [0] * size
        self.pings: dict = {}  # ObjectRef of an actor's first call -> its slot
        self.replaced = 0
        self.forks = 0  # the actors' solver children forked from the zygote, as they started
        self.t0 = time.monotonic()
        self.ready_at: list[float | None] = [None] * size  # seconds after creation each slot was first ready
        for i in range(size):
            self._create(i)

    def _create(self, i: int) -> None:
        self.actors[i] = self.actor_cls.remote(self.job, self.zygote)
        self.ready[i] = False
        self.pings[self.actors[i].stats.remote()] = i

    def grow(self) -> None:
        """One more actor (the local solver's place, when its child could not start)."""
        for lst, value in ((self.actors, None), (self.ready, False), (self.load, 0), (self.ready_at, None)):
            lst.append(value)
        self._create(len(self.actors) - 1)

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
            stats = self.ray.get(ref)
            self.forks += int(stats.get("forks", 0))
            self.ready[i] = True
            if self.ready_at[i] is None:
                self.ready_at[i] = time.monotonic() - self.t0
        except self.ray.exceptions.RayError:
            self.replace(i, self.actors[i])

    def pick(self, depth: int) -> int | None:
        """The ready actor with the fewest tasks (None if every ready one has `depth`)."""
        slots = [i for i in range(len(self.actors)) if self.ready[i] and self.load[i] < depth]
        return min(slots, key=self.load.__getitem__) if slots else None

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)


@dataclass
class _Work:
    """The driver's bookkeeping of one run: queued tasks, outstanding ones, and the results of
    shards still being filled.

    Attributes:
        queue: (shard, work items, tries) tasks not yet submitted, in submission order.
        pending: per shard id, the (scene_index, pair_lo) of its work items not yet back.
        parts: per shard id, per scene index, the ItemResults back so far.
        in_flight: task ObjectRef -> (actor slot, actor, shard, work items, tries).
    """

    queue: deque
    pending: dict[str, set[tuple[int, int]]]
    parts: dict[str, dict[int, list]]
    in_flight: dict = field(default_factory=dict)
    by_id: dict[str, ShardAssignment] = field(default_factory=dict)
    complete: list[str] = field(default_factory=list)  # shards whose last work item is back, to commit
    queued_pairs: int = 0  # pair positions of the queued tasks

    def push(self, task: tuple, front: bool = False) -> None:
        """Queue `task` = (shard, items, tries) last (or first)."""
        (self.queue.appendleft if front else self.queue.append)(task)
        self.queued_pairs += _task_pairs(task[1])

    def take(self, limit: int | None = None, index: int = 0) -> tuple:
        """Pop the queued task at `index` (0: the first), cut to at most `limit` pairs (None:
        whole); the rest goes back to the front of the queue, and a pair range cut in two adds its
        second half to the shard's pending items. Returns (task, whether it was cut)."""
        if index:
            self.queue.rotate(-index)
            task = self.queue.popleft()
            self.queue.rotate(index)
            self.queue.appendleft(task)
        shard, items, tries = self.queue.popleft()
        self.queued_pairs -= _task_pairs(items)
        if limit is None or _task_pairs(items) <= limit:
            return (shard, items, tries), False
        head, rest = [], list(items)
        while rest and _task_pairs(head) + _task_pairs(rest[:1]) <= limit:
            head.append(rest.pop(0))
        if not head:  # the first item alone is too big: cut its pair range
            s, lo, hi = rest.pop(0)
            head, rest = [(s, lo, lo + limit)], [(s, lo + limit, hi), *rest]
            self.pending[shard.shard_id].add((s, lo + limit))
        self.push((shard, tuple(rest), tries), front=True)
        return (shard, tuple(head), tries), True


def _task_pairs(items) -> int:
    """Pair positions of a task's work items (scene, pair_lo, pair_hi)."""
    return sum(int(hi) - int(lo) for _, lo, hi in items)


def _queue_work(config: JobConfig, todo: list[ShardAssignment], workers: int) -> _Work:
    """Every task of the todo shards, in shard then scene then pair order (sizes: datagen.sharding)."""
    pps = config.pairs_per_scene
    num_scenes = sum(len(p.scene_indices) for p in todo)
    per_task = config.ray.pairs_per_task or pairs_per_task(num_scenes, pps, workers)
    step = config.ray.scenes_per_task if per_task >= pps else 1
    work = _Work(queue=deque(), pending={}, parts={p.shard_id: {} for p in todo},
                 by_id={p.shard_id: p for p in todo})
    for p in todo:
        items = work_items(p.scene_indices, pps, min(per_task, pps))
        work.pending[p.shard_id] = {(it[0], it[1]) for it in items}
        for k in range(0, len(items), step):
            work.push((p, tuple(tuple(it) for it in items[k:k + step]), 1))
    return work


def _limit(work: _Work, config: JobConfig, workers: int) -> int | None:
    """Most pairs the next task may hold (ray.split_tail: datagen.sharding.tail_pairs; else None)."""
    return tail_pairs(work.queued_pairs, workers) if config.ray.split_tail else None


def _next_task(work: _Work, config: JobConfig, solvers: int, costs: TaskCosts | None, summary: JobSummary):
    """Take the task to hand out next: at the end of the queue the longest predicted one
    (datagen.tail.longest_first, with `costs`; ray.split_tail), cut by the tail rule over
    `solvers` solver processes (_limit)."""
    index = longest_first(work.queue, costs, solvers) if costs is not None and config.ray.split_tail else 0
    task, cut = work.take(_limit(work, config, solvers), index)
    summary.task_splits += cut
    summary.longest_first += index > 0
    return task


def _scene_types(config: JobConfig):
    """scene index -> its scene type before it is built (the round_robin mix decides it), else None."""
    if config.scenes.order != "round_robin":
        return lambda scene_index: None
    entries = config.scenes.mix_entries()
    return lambda scene_index: scene_mix_entry(entries, scene_index)[0]


def _submit(work: _Work, pool: _ActorPool, max_in_flight: int, depth: int, config: JobConfig,
            summary: JobSummary, solvers: int, costs: TaskCosts | None = None) -> None:
    """Hand queued tasks to ready actors while fewer than `max_in_flight` are outstanding (the
    next task by _next_task; at the end of the queue one per actor, datagen.tail.tail_depth)."""
    while work.queue and len(work.in_flight) < max_in_flight:
        a = pool.pick(tail_depth(len(work.queue), solvers, depth) if config.ray.split_tail else depth)
        if a is None:
            return
        shard, items, tries = _next_task(work, config, solvers, costs, summary)
        pool.load[a] += 1
        ref = pool.actors[a].solve.remote([tuple(it) for it in items])
        work.in_flight[ref] = (a, pool.actors[a], shard, items, tries)


def _retry(ray, exc: Exception, work: _Work, pool: _ActorPool, task: tuple, config: JobConfig,
           summary: JobSummary, log) -> None:
    """A task's actor died: replace the actor and queue the task first for another one.

    Raises:
        DatagenError: the task has had ray.max_retries + 1 tries.
    """
    a, actor, shard, items, tries = task
    if tries > config.ray.max_retries:
        raise _task_error(ray, exc, list(items), shard.shard_id, config, tries) from exc
    if pool.actors[a] is actor:
        pool.replace(a, actor)
        pool.load[a] = 0
    summary.task_retries += 1
    log(f"a solver actor died ({type(exc).__name__}); its task for scenes {sorted({it[0] for it in items})} "
        f"goes to another (try {tries + 1} of {config.ray.max_retries + 1})")
    work.push((shard, items, tries + 1), front=True)


def _add_phase(summary: JobSummary, name: str, seconds: float) -> None:
    summary.phases[name] = summary.phases.get(name, 0.0) + float(seconds)


#: Prefix of the reason of a scene its generator rejected (scenes.exceptions.SceneRejected, datagen.solver).
REJECTED_PREFIX = "scene_rejected"


def _resolve_known(work: _Work, item_results: list) -> list:
    """Results, without running them, of the queued pair ranges that `item_results` already decide;
    those ranges are taken off the queue (a task left empty goes).

    - A scene found rejected: every queued range of it. A rejection is a pure function of (job
      seed, scene index): every other pair range would build the scene again (≈ 1–2 CPU-s for a
      paper-config scene, on each solver that gets a range) only to come back the same.
    - A scene built with fewer pairs than `pairs_per_scene` (its candidates allowed no more; the
      paper config asks for 49): the queued positions past its last pair, which hold no problem.
      A range that straddles the end is cut there. Otherwise they would be handed out as work (a
      solver that has not built the scene builds it, to find nothing to solve) and counted as work
      by the tail rule, which then cuts the real ranges too late (round 6: a 1,000-problem paper job
      idled one core for ≈ 2 s at its end behind such phantom ranges).

    Each copy is the known result for its pair range with no rows and no work counted;
    merge_scene_parts gives the scene the same merged result as running every range would (the
    solver answers a range past the scene's pairs with no rows), so the dataset is the same.
    """
    known = {}  # scene index -> (a result of it, its first pair position that holds no problem)
    for r in item_results:
        if (r.reason or "").startswith(REJECTED_PREFIX):
            known[r.scene_index] = (r, 0)
        elif r.ok:
            known[r.scene_index] = (r, len(r.pair_indices))
    if not known or not work.queue:
        return []
    copies, queue = [], deque()
    for shard, items, tries in work.queue:
        stay = []
        for s, lo, hi in items:
            if s not in known or int(hi) <= known[s][1]:
                stay.append((s, lo, hi))
                continue
            r, n = known[s]
            if int(lo) < n:  # straddles the scene's last pair: solve up to it
                stay.append((s, lo, n))
                lo = n
            copies.append(dataclasses.replace(
                r, pair_lo=int(lo), pair_hi=int(hi), rows=[], trajectories=[], timeouts=0, crashes=0,
                scene_rebuilds=0, build_s=0.0, solve_s=0.0, build_cpu_s=0.0, solve_cpu_s=0.0, shared_cpu_s=0.0))
        if stay:
            queue.append((shard, tuple(stay), tries))
    work.queue = queue
    work.queued_pairs = sum(_task_pairs(items) for _, items, _ in queue)
    return copies


def _record(work: _Work, shard_id: str, item_results: list, summary: JobSummary, bar: _Progress, log,
            costs: TaskCosts | None = None) -> None:
    """File a task's item results under their shard and count them (and resolve the queued pair
    ranges they decide, _resolve_known: a scene lies in one shard); `costs` learns their times."""
    problems = accepted = 0
    if costs is not None:
        for r in item_results:
            costs.record(r.scene_type, r.pair_lo, r.pair_hi, r.build_s + r.solve_s)
    resolved = _resolve_known(work, item_results)
    summary.resolved_ranges += len(resolved)
    for r in [*item_results, *resolved]:
        _add_phase(summary, "scene_build_s", r.build_s)
        _add_phase(summary, "solve_s", r.solve_s)
        _add_phase(summary, "scene_build_cpu_s", r.build_cpu_s)
        _add_phase(summary, "solve_cpu_s", r.solve_cpu_s)
        _add_phase(summary, "shared_checker_cpu_s", r.shared_cpu_s)
        work.parts[shard_id].setdefault(r.scene_index, []).append(r)
        work.pending[shard_id].discard((r.scene_index, r.pair_lo))
        if not work.pending[shard_id] and shard_id not in work.complete:
            work.complete.append(shard_id)
        problems += len(r.rows)
        accepted += r.accepted
        summary.timeouts += r.timeouts
        summary.crashes += r.crashes
        summary.scene_rebuilds += r.scene_rebuilds
        if r.scene_rebuilds:
            log(f"scene {r.scene_index}: its solver process died while building it {r.scene_rebuilds} time(s); "
                f"rebuilt on a fresh one" + ("" if r.ok else f", then gave up ({r.reason})"))
    summary.problems += problems
    summary.accepted += accepted
    bar.update(problems, accepted)


def _commit_if_complete(work: _Work, shard_id: str, job: dict, writer: DatasetWriter, summary: JobSummary,
                        t0: float) -> None:
    """Write and commit shard `shard_id` once its last work item is back."""
    if work.pending[shard_id]:
        return
    from datagen.assemble import assemble_shard, merge_scene_parts

    t_assemble = time.monotonic()
    results = {i: merge_scene_parts(ps, job) for i, ps in work.parts.pop(shard_id).items()}
    summary.failed_scenes += sum(1 for r in results.values() if not r.ok)
    data = assemble_shard(work.by_id[shard_id], results)
    t_write = time.monotonic()
    writer.write_shard(data)
    _add_phase(summary, "assemble_s", t_write - t_assemble)
    _add_phase(summary, "write_s", time.monotonic() - t_write)
    if summary.first_commit_s is None:
        summary.first_commit_s = time.monotonic() - t0
    summary.shards_written += 1
    del work.pending[shard_id]


@dataclass
class _Loop:
    """What the driver's loop needs besides the work: the job, the pool, where results go."""

    ray: object
    config: JobConfig
    job: dict
    pool: _ActorPool
    writer: DatasetWriter
    summary: JobSummary
    bar: _Progress
    log: object
    t0: float
    costs: TaskCosts | None = None  # seconds per pair position by scene type (datagen.tail)
    dry_at: dict = field(default_factory=dict)  # actor slot -> when it last went idle with the queue empty
    hinted_cold: bool = False  # the local solver's cold numba cache was reported (LocalSolver.cold_cache_hint)


def _collect(loop: _Loop, work: _Work, ref) -> None:
    """File the result of an actor's task `ref` (or queue the task again if its actor died)."""
    ray, pool, config = loop.ray, loop.pool, loop.config
    task = work.in_flight.pop(ref)
    a, actor, shard, items, tries = task
    if pool.actors[a] is actor:
        pool.load[a] -= 1
    try:
        item_results = ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        raise _task_error(ray, exc, list(items), shard.shard_id, config, tries) from exc
    except ray.exceptions.RayError as exc:  # the actor died: the task goes to another
        _retry(ray, exc, work, pool, task, config, loop.summary, loop.log)
        return
    if not work.queue and pool.load[a] == 0:
        loop.dry_at[a] = time.monotonic()
    _record(work, shard.shard_id, item_results, loop.summary, loop.bar, loop.log, loop.costs)


def _drive_local(loop: _Loop, work: _Work, local, solvers: int):
    """File the local solver's finished tasks and keep it holding two (cut by the tail rule over
    `solvers` solver processes). Its child could not start: its tasks go back to the front of the
    queue, it is closed and one more actor takes its place. Returns the local solver, or None once
    it is closed."""
    if local is None:
        return None
    done, back = local.collect()
    if not loop.hinted_cold and (hint := local.cold_cache_hint()) is not None:
        loop.hinted_cold = True
        loop.log(hint)
    for (shard, _, _), item_results, seconds in done:
        _add_phase(loop.summary, "local_solve_s", seconds)
        loop.summary.local_tasks += 1
        _record(work, shard.shard_id, item_results, loop.summary, loop.bar, loop.log, loop.costs)
    for task in reversed(back):  # never done: queued again, in their order, for the actors
        work.push(task, front=True)
    local.can_take()  # (finds a failed warm-up too)
    if local.failed:
        for task in reversed(local.give_back()):
            work.push(task, front=True)
        loop.pool.grow()
        loop.log("the driver's local solver process did not start; a solver actor takes its place")
        return None
    _feed_local(work, local, loop.config, solvers, loop.summary, loop.costs)
    return local


#: Tasks the driver's local solver holds (one solving, one queued behind it), as an actor does.
LOCAL_DEPTH = 2
#: Seconds the driver's loop waits for a result while the local solver holds fewer than
#: LOCAL_DEPTH tasks and more are queued (the end of a job, datagen.tail.tail_depth: its next task
#: waits on the driver noticing it is done); 0.2 s otherwise.
LOCAL_TAIL_POLL_S = 0.005


def _feed_local(work: _Work, local, config: JobConfig, solvers: int, summary: JobSummary,
                costs: TaskCosts | None = None) -> None:
    """Hand the local solver queued tasks while it can take them (the next task by _next_task; at
    the end of the queue one at a time, datagen.tail.tail_depth)."""
    while work.queue and local.can_take(tail_depth(len(work.queue), solvers, LOCAL_DEPTH)
                                        if config.ray.split_tail else LOCAL_DEPTH):
        local.submit(_next_task(work, config, solvers, costs, summary))


def _commit_complete(loop: _Loop, work: _Work) -> None:
    """Write and commit every shard whose last work item is back (the driver's loop calls it after
    handing out the next tasks, so no solver waits on a shard write)."""
    while work.complete:
        _commit_if_complete(work, work.complete.pop(0), loop.job, loop.writer, loop.summary, loop.t0)


def _run_tasks(ray, config: JobConfig, todo: list[ShardAssignment], writer: DatasetWriter, summary: JobSummary,
               progress: bool, log=None, t0: float | None = None, local=None, work: _Work | None = None,
               zygote: str | None = None) -> None:
    """Run the todo shards' work items on a pool of warm solver actors (one of the workers being the
    driver's local solver when given, datagen.local_solver) and commit each shard as its last work
    item arrives. `work`: the queue when the driver built it before Ray was up (the local solver
    may hold some of its tasks already); None: built here. `zygote`: the socket of the job's
    solver zygote (datagen.zygote) the actors fork their solvers from, or None.

    Fault tolerance is the driver's: a task whose actor died (worker process, node, or its result
    object lost) goes back to the front of the queue for another actor, at most ray.max_retries
    times; the dead actor is replaced by a fresh one. A task that raised is a bug and ends the job.
    """
    from datagen.tasks import SolverActor

    job = config.to_dict()
    entry_local = local  # (the loop drops `local` when it is done or gives up)
    workers = _num_workers(ray, config)
    if work is None:
        work = _queue_work(config, todo, workers)
    if local is not None and workers < 2:  # the cluster came up smaller than planned
        for task in reversed(local.give_back()):  # its tasks, solved or not, go to the one actor
            work.push(task, front=True)
        local = None
    actor_cls = ray.remote(SolverActor).options(num_cpus=config.ray.cpus_per_task, max_restarts=0,
                                                max_task_retries=0)
    pool = _ActorPool(ray, actor_cls, job, workers - (local is not None), zygote)
    max_in_flight = config.ray.max_in_flight or 2 * workers
    depth = max(1, -(-max_in_flight // workers))
    done_before = sum(s.num_problems for s in writer.manifest.shards)
    bar = _Progress(max(config.total_scenes * config.problems_per_scene, done_before), done_before, progress)
    loop = _Loop(ray, config, job, pool, writer, summary, bar, log or (lambda msg: None),
                 time.monotonic() if t0 is None else t0, TaskCosts(_scene_types(config)))
    try:
        while work.queue or work.in_flight or (local is not None and local.busy):
            solvers = len(pool.actors) + (local is not None)
            _submit(work, pool, max_in_flight, depth, config, summary, solvers, loop.costs)
            local = _drive_local(loop, work, local, solvers)
            _commit_complete(loop, work)
            refs = list(work.in_flight) + list(pool.pings)
            if local is None:
                timeout = 1.0
            else:  # the local solver's results are polled: often while its next task waits on it
                timeout = LOCAL_TAIL_POLL_S if work.queue and local.held < LOCAL_DEPTH else 0.2
            ready = []
            if refs:
                ready = ray.wait(refs, num_returns=1, timeout=timeout)[0]
            elif local is not None and local.busy:  # only the local solver works: wake when it is done
                local.wait(timeout=1.0)
            elif work.queue:
                time.sleep(timeout)
            for ref in ready:
                if ref in pool.pings:
                    pool.on_ping(ref)
                else:
                    _collect(loop, work, ref)
        _commit_complete(loop, work)
        end = time.monotonic()
        summary.phases["tail_idle_s"] = sum(end - t for t in loop.dry_at.values())
    finally:
        summary.forked_solvers += pool.forks + (entry_local.sp.forks if entry_local is not None else 0)
        ready = [t for t in pool.ready_at if t is not None]
        if ready:
            summary.phases["first_actor_ready_s"], summary.phases["all_actors_ready_s"] = min(ready), max(ready)
        bar.close()
        pool.close()
        if local is not None:
            local.close()
