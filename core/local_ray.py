"""A Ray cluster of this process's own, on the loopback interface, and its reaper.

Used by every entry point that starts Ray without an address (`mpigen generate`, `mpigen plan
--workers N`, the tests): never a cluster that happens to run on the machine, every server bound
to 127.0.0.1, no agent left behind when the driver dies. datagen/runtime.py explains the Ray 2.61
details; this module imports nothing of mpigen's (ray lazily, from the caller).
"""

from __future__ import annotations

import os
import subprocess
import sys

__all__ = ["LOOPBACK_ENV", "shutdown_ray", "start_local_ray"]

#: Environment switch that keeps a local Ray node on the loopback interface (datagen/runtime.py).
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def start_local_ray(ray, *, num_cpus: int | None, include_dashboard: bool = False, **kwargs):
    """``ray.init(address="local", ...)`` bound to 127.0.0.1, plus the reaper; returns Ray's context.

    Args:
        ray: the imported ray module.
        num_cpus: CPUs of the local node (None: all).
        include_dashboard: start the dashboard (on 127.0.0.1).
        kwargs: more ``ray.init`` arguments (defaults: quiet logging, no log forwarding).
    """
    from ray._private import ray_constants

    before_env, before_const = os.environ.get(LOOPBACK_ENV), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[LOOPBACK_ENV] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        options = dict(log_to_driver=False, configure_logging=True, logging_level="WARNING") | kwargs
        ctx = ray.init(address="local", num_cpus=num_cpus, include_dashboard=None if include_dashboard else False,
                       dashboard_host="127.0.0.1", _node_ip_address="127.0.0.1", **options)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = before_const
        if before_env is None:
            os.environ.pop(LOOPBACK_ENV, None)
        else:
            os.environ[LOOPBACK_ENV] = before_env
    _start_reaper(ray)
    return ctx


# ----------------------------------------------------------------------------- reaper
def process_cmdline(pid: int) -> str:
    """The command line of `pid` from /proc (arguments joined by spaces); "" if it is gone."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _start_time(pid: int) -> int | None:
    """Start time of `pid` in clock ticks since boot (/proc/<pid>/stat field 22); None if gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    if fields and fields[0] == b"Z":
        return None
    return int(fields[19])


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat", "rb") as f:
                    ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _start_reaper(ray) -> None:
    """Hand this cluster's processes (pid, start time) to a reaper that outlives a killed driver."""
    if not sys.platform.startswith("linux"):
        return
    procs = [(p, t) for p in _descendants(os.getpid()) if (t := _start_time(p)) is not None]
    if not procs:
        return
    reaper = subprocess.Popen([sys.executable, "-m", "core.local_ray", *(f"{p}:{t}" for p, t in procs)],
                              stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True, close_fds=True)
    # the pipe's write end lives only in this process: it closes when the driver ends, however
    # it ends; keep it (and the Popen, so no ResourceWarning) on the ray module's worker object
    ray._private.worker.global_worker._mpigen_reaper = reaper  # noqa: SLF001


def shutdown_ray(ray) -> None:
    """ray.shutdown(), then let the reaper (if any) clean up and exit."""
    ray.shutdown()
    reaper = getattr(ray._private.worker.global_worker, "_mpigen_reaper", None)  # noqa: SLF001
    if reaper is not None:
        ray._private.worker.global_worker._mpigen_reaper = None  # noqa: SLF001
        reaper.stdin.close()
        try:
            reaper.wait(timeout=30)
        except subprocess.TimeoutExpired:
            reaper.kill()
            reaper.wait()


#: Seconds the targets get after the SIGTERM before the SIGKILL (a process that cleans up on
#: SIGTERM, like datagen's solver zygote removing its socket directory, gets to finish).
REAP_GRACE_S = 2.0


def _reap(targets: list[tuple[int, int]], grace_s: float = REAP_GRACE_S) -> None:
    """Block until stdin closes (the driver ended), then SIGTERM the targets still alive, and
    SIGKILL those alive `grace_s` later.

    The targets are every descendant of the driver when Ray started, so also processes of the
    caller's that end themselves on the driver's death and clean up on the way (the solver
    zygote); a SIGKILL first raced with that clean-up (round 11: a zygote's socket directory left
    behind in 2 of 5 runs of tests/datagen/test_zygote.py's killed-driver test).
    """
    import signal
    import time

    try:
        while sys.stdin.buffer.read(1):
            pass
    except OSError:
        pass
    alive = targets
    for sig in (signal.SIGTERM, signal.SIGKILL):
        alive = [(pid, started) for pid, started in alive if _start_time(pid) == started]
        for pid, _ in alive:
            try:
                os.kill(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + grace_s
        while sig == signal.SIGTERM and time.monotonic() < deadline:
            alive = [(pid, started) for pid, started in alive if _start_time(pid) == started]
            if not alive:
                return
            time.sleep(0.05)


if __name__ == "__main__":
    _reap([(int(p), int(t)) for p, t in (a.split(":") for a in sys.argv[1:])])
