"""The work of a job on Ray: solver actors that keep one warm solver child process across tasks.

A `SolverActor` (one per Ray worker slot, created by the driver) owns one `SolverProcess`: a
datagen.solver child that imports the planners, loads the numba caches and builds its checkers
once, then serves every task the actor gets. Each task is a list of `WorkItem`s (a scene and a range
of its pair positions) and returns plain values (dicts, lists, numpy arrays) that the driver turns
into shards; a task never writes anything and is a pure function of (job config, work items), so a
retried task returns the same result and the driver, which owns every commit, counts it once.

Hard timeout: a (pair, expert) solve that exceeds 2 x problem_timeout_s (its two directions) is cut
by SIGKILLing the child; both directions are recorded with error code `timeout`, a fresh child is
started and the task goes on. A child that dies on its own (or is killed by anyone) while solving
records `worker_crash` for that (pair, expert); killed while building a scene, the scene is rebuilt
on a fresh child (up to `SCENE_BUILD_ATTEMPTS` builds), and a child killed while starting is
restarted (up to `START_ATTEMPTS` starts). So every problem of a built scene leaves a row, whatever
dies when. None of this depends on the planner cooperating.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import NamedTuple

from schemas.ids import DIRECTIONS, problem_id
from schemas.records import SceneRecord, TrajectoryRecord

from datagen.exceptions import SolverProcessError
from datagen.protocol import FrameEOF, FrameTimeout, recv, send
from datagen.results import ItemResult, failed_rows, job_experts, outcome_row

#: Seconds a fresh solver process may take to import its libraries and answer `init`.
STARTUP_TIMEOUT_S = 300.0
#: Starts of a solver process before `SolverProcess.start` gives up (a child killed while starting).
START_ATTEMPTS = 3
#: Builds of one scene (each on a fresh child after a crash) before it is recorded as `scene_crash`.
SCENE_BUILD_ATTEMPTS = 3
#: TEST ONLY (debug_kill_scene_builds): marks a build request whose child is SIGKILLed before it arrives.
_DEBUG_KILL_DELAY_S = 0.05


#: Thread pools of the numerical libraries in a solver child: one thread each. A job runs one solver
#: per core, and the solvers' matrices are small (7 x 7, a few hundred knots): OpenBLAS's worker
#: threads only spin after each call, on the cores the other solvers need (round 11: 2-4 % of a
#: solver's samples in `blas_thread_server`; the same records with one thread). A value the user
#: set in the environment is kept.
SOLVER_THREAD_LIMITS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def solver_env(environ=None) -> dict[str, str]:
    """The environment a solver child (or the solver zygote) starts with: `environ` (default
    os.environ) with SOLVER_THREAD_LIMITS where it does not set them."""
    env = dict(os.environ if environ is None else environ)
    for key, value in SOLVER_THREAD_LIMITS.items():
        env.setdefault(key, value)
    return env


class WorkItem(NamedTuple):
    """One scene's share of a task: pair positions [pair_lo, pair_hi) of the built scene's pairs
    (positions past the scene's actual pair count are empty)."""

    scene_index: int
    pair_lo: int
    pair_hi: int


#: Seconds a child that failed to start gets to exit, so its exit status can be reported.
EXIT_STATUS_WAIT_S = 2.0


class SolverProcess:
    """A solver child process with deadline-bounded requests.

    Args:
        config: the job config as a dict (JobConfig.to_dict()).
        zygote: the Unix socket of the job's solver zygote on this machine (datagen.zygote): each
            child is forked warm from it; None, or once the zygote cannot be reached, a fresh
            `python -m datagen.solver` is spawned.
    """

    def __init__(self, config: dict, zygote: str | None = None):
        self.config = config
        self.zygote = zygote
        self.forks = 0  # children the zygote forked for this object
        self.proc = None  # subprocess.Popen, or datagen.zygote.ForkedChild
        self.restarts = 0  # kills (timeouts, crashes) of this object's children
        self.starts = 0  # children started successfully
        self.failed_starts = 0  # children that died or hung before answering `init`
        self.debug_kill_next_start = False  # TEST ONLY: SIGKILL the next child right after spawning it
        self.scene: tuple[int, dict, dict] | None = None  # (scene_index, header, arrays) the child holds
        self.retired = False  # set by retire(): no new child may start

    def retire(self) -> None:
        """Start no child from now on: a request that needs one raises SolverProcessError (the
        driver's LocalSolver stops this way while its thread may still be solving)."""
        self.retired = True

    def _spawn(self) -> None:
        if self.retired:
            raise SolverProcessError("the solver process was retired: no new child starts")
        self.scene = None
        if self.zygote is not None and self._fork():
            return
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "datagen.solver", str(to_child_r), str(from_child_w)],
            pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL, close_fds=True, env=solver_env())
        os.close(to_child_r)
        os.close(from_child_w)
        self._w, self._r = to_child_w, from_child_r
        self._debug_kill()

    def _fork(self) -> bool:
        """A child forked warm by the zygote (False, and the zygote forgotten, when it cannot be
        reached: this object spawns its children from then on)."""
        from datagen.zygote import fork_solver

        try:
            self._r, self._w, self.proc = fork_solver(self.zygote, STARTUP_TIMEOUT_S)
        except (OSError, FrameEOF, FrameTimeout):
            self.zygote = None
            return False
        self.forks += 1
        self._debug_kill()
        return True

    def _debug_kill(self) -> None:
        if self.debug_kill_next_start:
            self.debug_kill_next_start = False
            self.proc.send_signal(signal.SIGKILL)

    def start(self, attempts: int = START_ATTEMPTS) -> None:
        """Start a child and wait for its `init` answer, retrying a child that dies or hangs.

        Raises:
            SolverProcessError: `attempts` children in a row did not start (their exit statuses
                are in the message).
        """
        codes = []
        for _ in range(attempts):
            self._spawn()
            try:
                send(self._w, {"op": "init", "config": self.config})
                recv(self._r, time.monotonic() + STARTUP_TIMEOUT_S)
                self.starts += 1
                return
            except (FrameEOF, FrameTimeout, BrokenPipeError, OSError):
                try:  # its pipe closes a moment before it exits: give the status a moment to appear
                    codes.append(self.proc.wait(timeout=EXIT_STATUS_WAIT_S))
                except subprocess.TimeoutExpired:
                    codes.append(None)  # hung: _reap SIGKILLs it
                self._reap()
                self.failed_starts += 1
        raise SolverProcessError(
            f"the solver process did not start in {attempts} attempts (exit statuses {codes}; "
            f"-9 is SIGKILL); see the Ray worker log")

    def request(self, header: dict, timeout_s: float, debug_kill_after_s: float | None = None) -> tuple[dict, dict]:
        """Send one request and wait at most `timeout_s` for the answer (starts a child if none).

        Args:
            debug_kill_after_s: TEST ONLY: SIGKILL the child before the request reaches it (the
                value is unused; a kill after sending raced a fast answer: flaky tests), so the
                request always meets a dead child, as a crash mid-build does.

        Raises:
            FrameTimeout: no answer in time (the caller kills the process).
            FrameEOF: the process died.
            SolverProcessError: no child could be started.
        """
        if self.proc is None:
            self.start()
        if debug_kill_after_s is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()
        try:
            send(self._w, header)
        except (BrokenPipeError, OSError):
            raise FrameEOF() from None
        return recv(self._r, time.monotonic() + timeout_s)

    def _reap(self) -> None:
        try:
            self.proc.send_signal(signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        self.proc = None
        self.scene = None

    def kill(self) -> None:
        """SIGKILL the process (a hung planner cannot delay this) and reap it."""
        if self.proc is None:
            return
        self._reap()
        self.restarts += 1

    def close(self) -> None:
        if self.proc is None:
            return
        try:
            send(self._w, {"op": "exit"})
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self._reap()

    def __enter__(self) -> SolverProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _build_scene(sp: SolverProcess, config: dict, result: ItemResult, debug_kill: set[int]) -> tuple[dict, dict] | None:
    """The scene's (header, arrays) answer, built on `sp`'s child (or its cached copy there).

    A child that dies while building is replaced and the scene rebuilt (it is a pure function of
    (seed, scene index)); after SCENE_BUILD_ATTEMPTS crashes, or a build past scene_timeout_s,
    result.reason says why and None is returned. Crashes and rebuilds are counted in `result`.
    """
    scene_index = result.scene_index
    if sp.scene is not None and sp.scene[0] == scene_index and sp.proc is not None:
        return sp.scene[1], sp.scene[2]
    t0 = time.monotonic()
    try:
        return _build_attempts(sp, config, result, debug_kill)
    finally:
        result.build_s += time.monotonic() - t0


def _build_attempts(sp: SolverProcess, config: dict, result: ItemResult, debug_kill: set[int]) -> tuple[dict, dict] | None:
    """_build_scene's attempts on fresh children (see there)."""
    scene_index = result.scene_index
    for attempt in range(SCENE_BUILD_ATTEMPTS):
        if attempt == 0 and scene_index in debug_kill:
            sp.debug_kill_next_start = True  # the replacement child dies too, while starting
        try:
            head, arrays = sp.request({"op": "scene", "scene_index": scene_index}, float(config["scene_timeout_s"]),
                                      _DEBUG_KILL_DELAY_S if attempt == 0 and scene_index in debug_kill else None)
        except FrameTimeout:
            sp.kill()
            result.reason = "scene_timeout"
            return None
        except FrameEOF:
            sp.kill()
            result.crashes += 1
            result.scene_rebuilds += 1
            continue
        sp.scene = (scene_index, head, arrays)
        result.build_cpu_s += float(head.get("cpu_s", 0.0))
        return head, arrays
    result.reason = "scene_crash"
    return None


def _start_item(sp: SolverProcess, config: dict, item: WorkItem, debug_kill: set[int]) -> ItemResult:
    """The item's result with its scene built (or result.reason saying why not), no rows yet."""
    result = ItemResult(item.scene_index, item.pair_lo, item.pair_hi)
    built = _build_scene(sp, config, result, debug_kill)
    if built is None:
        return result
    head, arrays = built
    result.scene_type = head.get("scene_type")
    if not head["ok"]:
        result.reason = head["reason"]
        return result
    result.problem_type = head["problem_type"]
    result.pair_indices = tuple(int(i) for i in head["pair_indices"])
    result.scene = SceneRecord.from_arrays(arrays)
    return result


def _solve_pair(sp: SolverProcess, config: dict, result: ItemResult, pair_index: int, expert: str,
                hang: bool, debug_kill: set[int]) -> None:
    """Solve one (pair, expert) of the item's scene on `sp` and append its two rows (and accepted
    trajectory records) to `result`: rows with `timeout` / `worker_crash` when the child was cut
    or died (or the scene could not be rebuilt on a fresh one)."""
    scene_index, scene = result.scene_index, result.facts()
    t0 = time.monotonic()
    # after a kill the fresh child rebuilds the (deterministic) scene first
    if sp.proc is None or sp.scene is None or sp.scene[0] != scene_index:
        rebuild = ItemResult(scene_index)
        rebuilt = _build_scene(sp, config, rebuild, debug_kill)
        result.crashes += rebuild.crashes
        result.scene_rebuilds += rebuild.scene_rebuilds
        result.build_s += rebuild.build_s
        result.build_cpu_s += rebuild.build_cpu_s
        if rebuilt is None:  # no child could rebuild the scene: this (pair, expert) still gets rows
            code = "timeout" if rebuild.reason == "scene_timeout" else "worker_crash"
            result.timeouts += code == "timeout"
            result.rows.extend(failed_rows(config, scene_index, pair_index, expert, code, time.monotonic() - t0, scene))
            return
    t_solve = time.monotonic()
    try:
        answer, arrays = sp.request({"op": "solve", "scene_index": scene_index, "pair_index": pair_index,
                                     "expert": expert, "hang": hang}, 2.0 * float(config["problem_timeout_s"]))
    except (FrameTimeout, FrameEOF) as exc:
        result.solve_s += time.monotonic() - t_solve
        sp.kill()
        code = "timeout" if isinstance(exc, FrameTimeout) else "worker_crash"
        result.timeouts += code == "timeout"
        result.crashes += code == "worker_crash"
        result.rows.extend(failed_rows(config, scene_index, pair_index, expert, code, time.monotonic() - t0, scene))
        return
    result.solve_s += time.monotonic() - t_solve
    result.solve_cpu_s += float(answer.get("cpu_s", 0.0))
    result.shared_cpu_s += float(answer.get("shared_cpu_s", 0.0))
    for outcome in answer["outcomes"]:
        d = outcome["direction"]
        result.rows.append(outcome_row(config, scene_index, pair_index, expert, d, scene, outcome))
        if outcome["accepted"]:
            result.trajectories.append(TrajectoryRecord.from_arrays(arrays, prefix=d + "."))


def _solve_item(sp: SolverProcess, config: dict, item: WorkItem, hang_ids: set[int], debug_kill: set[int]) -> ItemResult:
    """Build the item's scene and solve each of its (pair, expert)s in pair, expert order."""
    result = _start_item(sp, config, item, debug_kill)
    if not result.ok:
        return result
    for pair_index in result.pair_indices[item.pair_lo:item.pair_hi]:
        for expert in job_experts(config):
            hang = any(problem_id(config["seed"], item.scene_index, pair_index, d, expert) in hang_ids
                       for d in DIRECTIONS)
            _solve_pair(sp, config, result, pair_index, expert, hang, debug_kill)
    return result


def solve_items(sp: SolverProcess, config: dict, items: Sequence[WorkItem]) -> list[ItemResult]:
    """Solve every (pair, expert) of the given work items on `sp`; one datagen.results.ItemResult
    per item, in item order.

    Args:
        sp: the solver process to use (started on demand, restarted after kills).
        config: JobConfig.to_dict() of the job.
        items: WorkItems (scene, pair positions [pair_lo, pair_hi)).

    Raises:
        SolverProcessError: START_ATTEMPTS children in a row died or hung while starting.
    """
    hang_ids = set(int(i) for i in config.get("debug_hang_problem_ids", ()))
    debug_kill = set(int(i) for i in config.get("debug_kill_scene_builds", ()))
    return [_solve_item(sp, config, WorkItem(*map(int, it)), hang_ids, debug_kill) for it in items]


def solve_scenes(config: dict, scene_indices: Sequence[int]) -> list[ItemResult]:
    """Solve every (pair, expert) of whole scenes on a fresh solver process (one per call).

    The driver uses the warm `SolverActor` instead; this is the same work for one-off callers.
    Returns one result per scene (see solve_items).
    """
    big = 1 << 30
    with SolverProcess(config) as sp:
        return solve_items(sp, config, [WorkItem(int(si), 0, big) for si in scene_indices])


class SolverActor:
    """A Ray actor that keeps one warm solver child across tasks of one job.

    The child is started (and its experts warmed up: imports, numba caches, checker construction)
    when the actor is created, before its first task arrives, and replaced only after a kill (hard
    timeout) or a crash. Tasks are pure functions of their work items, so Ray may rerun one on a
    restarted actor (max_task_retries) without changing its result.

    Args:
        config: JobConfig.to_dict() of the job.
        zygote: the job's solver zygote socket on this machine (datagen.zygote), or None.
    """

    def __init__(self, config: dict, zygote: str | None = None):
        self.config = config
        self.sp = SolverProcess(config, zygote=zygote)  # (it spawns when the zygote cannot be reached)
        self.tasks = 0
        try:
            self.sp.start()
            self.sp.request({"op": "warmup"}, STARTUP_TIMEOUT_S)
        except (SolverProcessError, FrameEOF, FrameTimeout):
            self.sp.kill()  # the first task starts a child again (and reports if it cannot)

    def solve(self, items: Sequence[Sequence[int]]) -> list[ItemResult]:
        """Results of the work items [(scene_index, pair_lo, pair_hi), ...] (see solve_items)."""
        self.tasks += 1
        return solve_items(self.sp, self.config, [WorkItem(*map(int, it)) for it in items])

    def stats(self) -> dict:
        """Starts, failed starts, kills and tasks of this actor's solver (for tests and benchmarks)."""
        return {"pid": os.getpid(), "solver_pid": self.sp.proc.pid if self.sp.proc else None,
                "starts": self.sp.starts, "forks": self.sp.forks, "failed_starts": self.sp.failed_starts,
                "kills": self.sp.restarts,
                "tasks": self.tasks}

    def shutdown(self) -> None:
        self.sp.close()
