"""The driver's local solver: one of a local job's solver processes, working from the first seconds.

An in-process local cluster takes seconds to start (GCS, raylet, agents, worker processes) and
each solver actor then warms its solver child (imports, numba caches) before its first task; the
cores are half idle all that time. `LocalSolver` spawns one datagen.solver child of the driver's
own *before* `ray.init` (it imports and warms up while Ray starts) and solves tasks on it from a
thread of the driver, from the moment it is warm to the end of the job. It takes the place of one
solver actor (the driver starts one actor fewer), so a job runs as many solver processes as
before, and no extra warm-up is paid.

It takes its first tasks before `ray.init` too (the driver queues the job's work first): they
wait in its thread behind the warm-up, so the child solves from the moment it is warm, not from
the moment Ray is up. If the warm-up fails, or the cluster comes up with fewer than 2 workers, it
gives every task it holds back to the driver (`collect`, `give_back`), unsolved.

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
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as futures_wait

from datagen.exceptions import SolverProcessError

from datagen.tasks import STARTUP_TIMEOUT_S, SolverProcess, WorkItem, solve_items


#: Warm-up seconds above which the kernels were compiled rather than loaded (cold ≈ 23 s, warm
#: ≈ 0.8 s for the demo job's experts on the 2-core dev VM).
COLD_WARMUP_S = 8.0


class LocalSolver:
    """One driver-owned solver child that solves tasks like a solver actor.

    Like an actor it holds up to `depth` tasks (one solving, the next queued behind it in its
    thread), so its child never waits for the driver's loop between tasks.

    Args:
        job: JobConfig.to_dict() of the job.
        zygote: the job's datagen.zygote.SolverZygote: the child is forked from it once it is warm
            (None: spawned, and warmed up here).

    Attributes:
        failed: its child could not be started (or warmed up): the driver closes it and gives its
            tasks to the actors.
        tasks: tasks it finished; solve_s: their wall seconds.
    """

    def __init__(self, job: dict, zygote=None):
        self.job = job
        self.zygote = zygote
        self.sp = SolverProcess(job, zygote=None if zygote is None else zygote.path)
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mpigen-local-solver")
        self.warm: Future = self.executor.submit(self._warm)
        self.out: deque = deque()  # (task, future) in submission order
        self.failed = False
        self.closed = False
        self.tasks = 0
        self.solve_s = 0.0

    def _warm(self) -> float:
        """Start the child and warm it up; returns the warm-up's seconds (`cold_cache_hint`): the
        zygote's, when the child is forked from it (its own warm-up is then a no-op)."""
        if self.zygote is None or not self.zygote.wait_ready(STARTUP_TIMEOUT_S):
            self.sp.zygote = None  # no warm zygote: spawn and warm up a child of our own
        self.sp.start()
        reply, _ = self.sp.request({"op": "warmup"}, STARTUP_TIMEOUT_S)
        return float(self.zygote.ready_s) if self.sp.forks else float(reply.get("time_s", 0.0))

    def cold_cache_hint(self) -> str | None:
        """Once the warm-up is done: a line for the user when it took over COLD_WARMUP_S (numba
        compiled the kernels: its cache was cold, e.g. a fresh install), else None."""
        if not self.warm.done() or self.warm.exception() is not None or self.warm.result() <= COLD_WARMUP_S:
            return None
        return (f"the solver's warm-up took {self.warm.result():.0f} s: numba compiled its kernels (its cache "
                f"is cold, as after an install); run `mpigen warmup` once so later jobs only load them")

    def _solve(self, items: list[WorkItem]) -> tuple[list, float]:
        # runs in the one thread, after `_warm`: a failed warm-up fails every task queued behind it
        if self.warm.exception() is not None:
            raise SolverProcessError(f"the local solver's child did not start: {self.warm.exception()}")
        t0 = time.monotonic()
        return solve_items(self.sp, self.job, items), time.monotonic() - t0

    @property
    def busy(self) -> bool:
        """Holding tasks whose results the driver has not collected yet."""
        return bool(self.out)

    @property
    def held(self) -> int:
        """Tasks it holds whose results the driver has not collected yet."""
        return len(self.out)

    def wait(self, timeout: float) -> None:
        """Block until the oldest task it holds is done (or `timeout` [s]); at once if it holds none.
        The driver's loop waits here when no actor has work, so the job's last result is filed the
        moment it exists, not at the next poll."""
        if self.out:  # (a failed warm-up fails the task behind it at once)
            futures_wait([self.out[0][1]], timeout=timeout)

    def _warm_failed(self) -> bool:
        """Whether its child could not start (sets `failed` once the warm-up has failed)."""
        if self.warm.done() and self.warm.exception() is not None:
            self.failed = True
        return self.failed

    def can_take(self, depth: int = 2) -> bool:
        """Working (warm, or warming up: a task waits behind the warm-up) and holding fewer than
        `depth` tasks; False once its warm-up failed (`failed`; `collect` gives back what it holds)."""
        return not (self._warm_failed() or self.closed or len(self.out) >= depth)

    def submit(self, task: tuple) -> None:
        """Queue `task` = (shard, items, tries) behind the ones it holds (only when `can_take`)."""
        if not self.can_take(depth=len(self.out) + 1):
            raise RuntimeError("Internal error: LocalSolver.submit while it cannot take a task")
        items = [WorkItem(*map(int, it)) for it in task[1]]
        self.out.append((task, self.executor.submit(self._solve, items)))

    def collect(self) -> tuple[list[tuple[tuple, list, float]], list[tuple]]:
        """(done, given_back): the finished tasks at the head of its queue as (task, item results,
        wall s), in order; and, once its child could not start (`failed`), every task it held, not
        done (the driver queues them again; the solver is closed)."""
        if not self.closed and self._warm_failed():
            return [], self.give_back()
        done = []
        while self.out and self.out[0][1].done():
            task, future = self.out.popleft()
            try:
                results, seconds = future.result()
            except SolverProcessError:
                self.failed = True
                return done, [task, *self.give_back()]
            self.tasks += 1
            self.solve_s += seconds
            done.append((task, results, seconds))
        return done, []

    def give_back(self) -> list[tuple]:
        """Close and return every task it holds, in order, solved or not (their results are dropped:
        the driver queues them again for the actors)."""
        back = [task for task, _ in self.out]
        self.close()
        self.out.clear()
        return back

    def close(self) -> None:
        """Stop: a clean exit of the child when idle; else SIGKILL it and let the thread finish
        (no new child can start), dropping unfinished tasks' results. Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self.sp.retire()
        for _, future in self.out:
            future.cancel()  # the queued ones never start
        if not self.warm.done() and self.zygote is not None:
            self.zygote.close()  # the thread may be waiting for the zygote's warm-up: it stops now
        if not self.warm.done() or any(not f.done() for _, f in self.out):
            # only signal from here: the thread reaps the child (and closes its pipes) itself
            proc = self.sp.proc
            if proc is not None:
                proc.send_signal(signal.SIGKILL)
        self.executor.shutdown(wait=True)
        self.sp.close()


def start_local_solver(config, address: str | None, zygote=None) -> LocalSolver | None:
    """A LocalSolver for a datagen.config.JobConfig run on an in-process local cluster (address
    None) with `ray.local_solver` on and at least 2 workers (`local_workers`); else None.
    `zygote`: the job's datagen.zygote.SolverZygote, if any."""
    if address is not None or not config.ray.local_solver or local_workers(config) < 2:
        return None
    return LocalSolver(config.to_dict(), zygote=zygote)


def local_workers(config) -> int:
    """Solver processes of a job on an in-process local cluster: ray.num_workers, else the
    cluster's CPUs (ray.num_cpus, else this machine's) / cpus_per_task, at least 1."""
    import os

    if config.ray.num_workers is not None:
        return int(config.ray.num_workers)
    cpus = config.ray.num_cpus if config.ray.num_cpus is not None else (os.cpu_count() or 1)
    return max(1, int(cpus / config.ray.cpus_per_task))


__all__ = ["LocalSolver", "local_workers", "start_local_solver"]
