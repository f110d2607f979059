"""The driver's local solver: one of a local job's solver processes, working from the first seconds.

An in-process local cluster takes seconds to start (GCS, raylet, agents, worker processes) and
each solver actor then warms its solver child (imports, numba caches) before its first task; the
cores are half idle all that time. `LocalSolver` spawns one datagen.solver child of the driver's
own *before* `ray.init` (it imports and warms up while Ray starts) and solves tasks on it from a
thread of the driver, from the moment it is warm to the end of the job. It takes the place of one
solver actor (the driver starts one actor fewer), so a job runs as many solver processes as
before, and no extra warm-up is paid.

It is a `datagen.tasks.SolverProcess` like the actors': the same hard per-problem timeout (SIGKILL
of the child), the same crash handling, and results that are pure functions of (job config, work
items), so the driver files them like an actor's and the dataset is the same whoever solved what.
The child dies with the thread that spawned it (PR_SET_PDEATHSIG), so a killed driver leaves no
solver behind. Only for in-process local clusters of at least 2 workers (`ray.local_solver`): a
driver joining a cluster with --address may run on a machine with no cores to spare.
"""

from __future__ import annotations

import signal
import time
from concurrent.futures import Future, ThreadPoolExecutor

from datagen.tasks import STARTUP_TIMEOUT_S, SolverProcess, WorkItem, solve_items


class LocalSolver:
    """One driver-owned solver child that solves tasks like a solver actor.

    Args:
        job: JobConfig.to_dict() of the job.

    Attributes:
        task: the task it is solving (the driver's (shard, items, tries)), or None.
        last_task, last_task_s: the task `poll` last returned (or that raised) and its wall seconds.
        failed: its child could not be started (or warmed up): the driver closes it.
        tasks: tasks it finished.
    """

    def __init__(self, job: dict):
        self.job = job
        self.sp = SolverProcess(job)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mpigen-local-solver")
        self.future: Future = self.executor.submit(self._warm)
        self.task = None
        self.last_task = None
        self.last_task_s = 0.0
        self.failed = False
        self.closed = False
        self.tasks = 0
        self._t_task = 0.0

    def _warm(self) -> None:
        self.sp.start()
        self.sp.request({"op": "warmup"}, STARTUP_TIMEOUT_S)

    @property
    def idle(self) -> bool:
        """Warm and free for a task (False while warming up or solving, once failed or closed)."""
        if self.closed or self.failed or self.task is not None or not self.future.done():
            return False
        if self.future.exception() is not None:  # the warm-up failed: no child
            self.failed = True
            return False
        return True

    @property
    def busy(self) -> bool:
        """Solving a task whose result the driver has not collected yet."""
        return self.task is not None

    def submit(self, task: tuple) -> None:
        """Start solving `task` = (shard, items, tries) (only when `idle`)."""
        if not self.idle:
            raise RuntimeError("Internal error: LocalSolver.submit while not idle")
        self.task = task
        self._t_task = time.monotonic()
        self.future = self.executor.submit(solve_items, self.sp, self.job, [WorkItem(*map(int, it)) for it in task[1]])

    def poll(self):
        """(task, item results) once its task is done; None while solving or without a task.

        Raises:
            SolverProcessError: no child could be started for the task (`last_task` was not done:
                the driver queues it again).
        """
        if self.task is None or not self.future.done():
            return None
        self.last_task, self.task = self.task, None
        self.last_task_s = time.monotonic() - self._t_task
        results = self.future.result()  # raises what solve_items raised
        self.tasks += 1
        return self.last_task, results

    def close(self) -> None:
        """Stop: a clean exit of the child when idle; else SIGKILL it and let the thread finish
        (no new child can start), dropping the unfinished task's result. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self.sp.retire()
        if not self.future.done():
            # only signal from here: the thread reaps the child (and closes its pipes) itself
            proc = self.sp.proc
            if proc is not None:
                proc.send_signal(signal.SIGKILL)
        self.executor.shutdown(wait=True)
        self.sp.close()


def start_local_solver(config, address: str | None) -> LocalSolver | None:
    """A LocalSolver for a datagen.config.JobConfig run on an in-process local cluster (address
    None) with `ray.local_solver` on and at least 2 workers (`local_workers`); else None."""
    if address is not None or not config.ray.local_solver or local_workers(config) < 2:
        return None
    return LocalSolver(config.to_dict())


def local_workers(config) -> int:
    """Solver processes of a job on an in-process local cluster: ray.num_workers, else the
    cluster's CPUs (ray.num_cpus, else this machine's) / cpus_per_task, at least 1."""
    import os

    if config.ray.num_workers is not None:
        return int(config.ray.num_workers)
    cpus = config.ray.num_cpus if config.ray.num_cpus is not None else (os.cpu_count() or 1)
    return max(1, int(cpus / config.ray.cpus_per_task))


__all__ = ["LocalSolver", "local_workers", "start_local_solver"]
