"""The driver's start-up solver: real work while Ray and the solver actors start.

An in-process local cluster takes seconds to start (GCS, raylet, agents, worker processes) and
each solver actor then warms its solver child (imports, numba caches) before its first task; the
cores are half idle all that time. `StartupSolver` spawns one datagen.solver child of the driver's
own *before* `ray.init` (it imports and warms up while Ray starts) and solves small tasks on it,
from a thread of the driver, until every solver actor is ready; then it finishes its task and
stops, so it never competes with the actors for the cores.

It is a `datagen.tasks.SolverProcess` like the actors': the same hard per-problem timeout (SIGKILL
of the child), the same crash handling, and results that are pure functions of (job config, work
items), so the driver files them like an actor's and the dataset is the same whoever solved what.
The child dies with the thread that spawned it (PR_SET_PDEATHSIG), so a killed driver leaves no
solver behind. Only for local clusters (`ray.startup_solver`): a driver joining a cluster with
--address may run on a machine with no cores to spare.
"""

from __future__ import annotations

import signal
import time
from concurrent.futures import Future, ThreadPoolExecutor

from datagen.tasks import STARTUP_TIMEOUT_S, SolverProcess, WorkItem, solve_items


class StartupSolver:
    """One driver-owned solver child that works until the solver actors are ready.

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
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mpigen-startup-solver")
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
            raise RuntimeError("Internal error: StartupSolver.submit while not idle")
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


def start_startup_solver(job: dict, address: str | None, enabled: bool) -> StartupSolver | None:
    """A StartupSolver for a job on an in-process local cluster (address None) when `enabled`."""
    if address is not None or not enabled:
        return None
    return StartupSolver(job)


__all__ = ["StartupSolver", "start_startup_solver"]
