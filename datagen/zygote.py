"""The solver zygote: one warm solver process that forks every other solver process of a local job.

    python -m datagen.zygote READ_FD WRITE_FD LISTEN_FD

A fresh datagen.solver child pays ~1.4 CPU-s before its first problem (imports: toppra and
scipy.interpolate ~0.5 s, numba ~0.3 s, OMPL, pybullet; numba cache loads; the experts' warm-up)
on the 2-core dev VM. A local job runs one per core, and a killed child (hard timeout, crash) is
replaced by another cold one. The zygote pays that once: the driver starts it before `ray.init`
(`SolverZygote`), it warms a `datagen.solver.SolverState` for the job, then forks a warm solver per
connection on its Unix socket. The driver's local solver and every solver actor on the driver's
machine (`SolverProcess(..., zygote=path)`) get their child that way, restarts after a kill
included; a fork is ready in milliseconds.

Protocol: the driver binds and listens on the socket itself and hands the listening fd over, so a
client that connects while the zygote is still warming up waits in the backlog instead of failing.
The driver sends `init` (the job config) on the pipe; the zygote answers `{"ok", "pid", "time_s"}`
when warm. For each accepted connection it forks; the child sends `{"ok": true, "pid"}` on the
connection and then serves datagen.solver's requests on it (`datagen.solver.serve` with the warm
state: an `init` with the same config keeps it). A client that cannot connect, or gets no hello
(the zygote died), spawns a cold child as before (`SolverProcess` falls back by itself).

Lifetimes: the zygote dies with the driver (PR_SET_PDEATHSIG, as SIGTERM so that it removes its
socket and directory first) and exits when the driver's pipe closes; its children are reaped by
the kernel (SIGCHLD ignored). A forked child is not the
client's child, so PR_SET_PDEATHSIG cannot tie it to the client: a watchdog thread waits for the
client's end of the connection to close (POLLRDHUP) and ends the child then, even mid-solve, as
the death signal ends a spawned child. The client kills it on a timeout through a pidfd
(`ForkedChild`), which cannot hit a reused pid.

Fork safety: the zygote is single-threaded when it forks (it never solves; numba runs no thread
pool here; OpenBLAS re-creates its threads after a fork through its own atfork handlers), and the
forked child is a copy of a process that did nothing but import, construct and warm up. Results
are pure functions of (job config, work items), so a forked and a spawned child give the same
answers (tests/datagen/test_zygote.py), and the dataset does not depend on which solved what.
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from datagen.protocol import FrameEOF, FrameTimeout, recv, send

#: Name prefix of the private directory of a zygote's socket (tempfile.mkdtemp).
SOCKET_DIR_PREFIX = "mpigen-zygote-"
#: Connections the zygote's socket queues while it warms up (a node's actors connect at once).
BACKLOG = 256


class ForkedChild:
    """A Popen-like handle on a solver the zygote forked (not our child: signalled and waited for
    through a pidfd, so a reused pid is never hit). Its exit status is not ours to read: `wait`
    returns None."""

    def __init__(self, pid: int):
        self.pid = int(pid)
        try:
            self._pidfd: int | None = os.pidfd_open(self.pid)
        except ProcessLookupError:  # already gone
            self._pidfd = None

    def send_signal(self, sig: int) -> None:
        if self._pidfd is None:
            return
        try:
            signal.pidfd_send_signal(self._pidfd, sig)
        except ProcessLookupError:
            pass

    def wait(self, timeout: float | None = None) -> None:
        """Block until it exited (at most `timeout` s: subprocess.TimeoutExpired then)."""
        if self._pidfd is None:
            return None
        ready, _, _ = select.select([self._pidfd], [], [], timeout)
        if not ready:
            raise subprocess.TimeoutExpired(f"forked solver {self.pid}", timeout)
        os.close(self._pidfd)
        self._pidfd = None
        return None


def fork_solver(path: str, timeout_s: float) -> tuple[int, int, ForkedChild]:
    """Ask the zygote at `path` for a warm solver: (read fd, write fd, handle) of a forked child.
    The two fds are one connection (the write fd a dup, so each closes on its own).

    Raises:
        OSError: nothing listens at `path` (no zygote, or it died).
        FrameEOF, FrameTimeout: the zygote closed the connection, or gave no hello in `timeout_s`.
    """
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(path)
        fd = sock.detach()
    except OSError:
        sock.close()
        raise
    try:
        hello, _ = recv(fd, time.monotonic() + timeout_s)
        if not hello.get("ok"):
            raise FrameEOF()
        return fd, os.dup(fd), ForkedChild(int(hello["pid"]))
    except BaseException:
        os.close(fd)
        raise


class SolverZygote:
    """The driver's handle on the zygote process (see the module docstring).

    Args:
        job: JobConfig.to_dict() of the job.

    Attributes:
        path: its Unix socket (in a private temporary directory), for `SolverProcess(zygote=...)`.
    """

    def __init__(self, job: dict):
        folder = tempfile.mkdtemp(prefix=SOCKET_DIR_PREFIX)
        self.path = str(Path(folder) / "solver.sock")
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            listener.bind(self.path)
            listener.listen(BACKLOG)
        except OSError:
            listener.close()
            os.rmdir(folder)
            raise
        to_r, to_w = os.pipe()
        from_r, from_w = os.pipe()
        try:
            from datagen.tasks import solver_env  # the forks inherit its environment

            self.proc = subprocess.Popen(
                [sys.executable, "-m", "datagen.zygote", str(to_r), str(from_w), str(listener.fileno())],
                pass_fds=(to_r, from_w, listener.fileno()), stdin=subprocess.DEVNULL, close_fds=True,
                env=solver_env())
        finally:
            listener.close()  # the zygote holds the listening socket now: it closes when the zygote dies
            os.close(to_r)
            os.close(from_w)
        self._w, self._r = to_w, from_r
        self._lock = threading.Lock()  # wait_ready's read (the local solver's thread) against close
        self.ready_s: float | None = None  # its warm-up's seconds, once `wait_ready` saw it
        self.failed = False
        send(self._w, {"op": "init", "config": job})

    def wait_ready(self, timeout_s: float) -> bool:
        """Whether the zygote is warm (waits for it at most `timeout_s`); False for good once it
        died or did not answer in time (clients then spawn their own children)."""
        with self._lock:
            if self.ready_s is not None or self.failed or self.proc is None:
                return self.ready_s is not None and not self.failed
            try:
                reply, _ = recv(self._r, time.monotonic() + timeout_s)
                self.ready_s = float(reply.get("time_s", 0.0))
            except (FrameEOF, FrameTimeout, OSError):
                self.failed = True
            return not self.failed

    def close(self) -> None:
        """End the zygote (idle: a SIGKILL loses nothing; its forked children are their clients')
        and remove its socket. Safe to call twice."""
        proc = self.proc
        if proc is None:
            return
        proc.send_signal(signal.SIGKILL)  # first: a wait_ready blocked on its pipe sees EOF now
        proc.wait()
        with self._lock:
            if self.proc is None:
                return
            self.proc = None
            self.failed = self.failed or self.ready_s is None
            self._close_fds()

    def _close_fds(self) -> None:
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        _remove_socket(self.path)


def start_zygote(config, address: str | None) -> SolverZygote | None:
    """A SolverZygote for a datagen.config.JobConfig run on an in-process local cluster (address
    None) of at least 2 solver processes with `ray.solver_zygote` on; else None (a cluster joined
    with --address runs its actors on other machines, where the socket does not exist)."""
    from datagen.local_solver import local_workers

    if address is not None or not config.ray.solver_zygote or local_workers(config) < 2:
        return None
    if not (hasattr(os, "pidfd_open") and hasattr(signal, "pidfd_send_signal")):  # Linux >= 5.3 only
        return None
    try:
        return SolverZygote(config.to_dict())
    except OSError:  # no Unix socket here (e.g. a temporary directory past the 107-byte path limit)
        return None


def _die_with_client(fd: int) -> None:
    """In a forked child: end the process when the client's end of connection `fd` closes."""
    poller = select.poll()
    poller.register(fd, select.POLLRDHUP | select.POLLHUP)
    while True:
        for _, events in poller.poll():
            if events & (select.POLLRDHUP | select.POLLHUP | select.POLLERR):
                os._exit(0)


def _child(conn: socket.socket, state) -> None:
    """The forked solver: say hello, then serve the client on the connection (never returns)."""
    from datagen.solver import serve

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the zygote's clean-up is not the fork's
    fd = conn.detach()
    code = 1
    try:
        send(fd, {"ok": True, "pid": os.getpid()})
        threading.Thread(target=_die_with_client, args=(fd,), daemon=True, name="mpigen-die-with-client").start()
        code = serve(fd, fd, state)
    except BaseException:  # noqa: BLE001 - report, then die without OMPL teardown
        import traceback

        traceback.print_exc()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def serve_zygote(read_fd: int, write_fd: int, listen_fd: int) -> int:
    """Warm up for the job the driver sends, tell it, then fork a solver per connection until the
    driver's pipe closes."""
    from datagen.solver import SolverState

    header, _ = recv(read_fd)
    if header.get("op") != "init":
        raise RuntimeError(f"Internal error: the zygote expected init, got {header.get('op')!r}")
    state = SolverState(header["config"])
    reply = state.warmup()
    listener = socket.socket(fileno=listen_fd)
    signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the kernel reaps the forked children
    send(write_fd, {"ok": True, "pid": os.getpid(), "time_s": reply.get("time_s", 0.0)})
    while True:
        ready, _, _ = select.select([listener, read_fd], [], [])
        if read_fd in ready:  # the driver closed its pipe (or sent something: it only ever closes)
            # a dead driver also sends the death signal, often just after the EOF: it must not cut
            # the socket's removal short (main)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            return 0
        try:
            conn, _ = listener.accept()
        except OSError:
            continue
        try:
            pid = os.fork()
        except OSError:  # no fork now (e.g. a process limit): this client spawns its own child
            conn.close()
            continue
        if pid == 0:
            listener.close()
            for fd in (read_fd, write_fd):
                os.close(fd)
            _child(conn, state)
        conn.close()


def _terminate(signum, frame) -> None:
    """SIGTERM (the driver died): leave the serving loop; a second one is ignored, so that it does
    not interrupt the clean-up."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise SystemExit(0)


def _remove_socket(path: str) -> None:
    """Remove the zygote's socket and its private directory (SolverZygote's mkdtemp)."""
    folder = os.path.dirname(path)
    mine = os.path.basename(folder).startswith(SOCKET_DIR_PREFIX)
    for remove, p in ((os.unlink, path), (os.rmdir, folder if mine else None)):
        try:
            if p is not None:
                remove(p)
        except OSError:
            pass


def main(argv: list[str]) -> int:
    from datagen.solver import die_with_parent

    # the driver's death ends the zygote through SIGTERM, not SIGKILL: it removes its socket first
    signal.signal(signal.SIGTERM, _terminate)
    die_with_parent(signal.SIGTERM)
    listen_fd = int(argv[2])
    probe = socket.socket(fileno=listen_fd)
    path = probe.getsockname()
    probe.detach()
    try:
        code = serve_zygote(int(argv[0]), int(argv[1]), listen_fd)
    except (FrameEOF, SystemExit):
        code = 0
    except BaseException:  # noqa: BLE001 - report, then die without OMPL teardown
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        import traceback

        traceback.print_exc()
        code = 1
    _remove_socket(path)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    main(sys.argv[1:])


__all__ = ["ForkedChild", "SolverZygote", "fork_solver", "start_zygote"]
