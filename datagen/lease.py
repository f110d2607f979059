"""The exclusive writer lease of an output location: one live job writes a dataset at a time.

A job (`mpigen generate`, fresh or `--resume`, and `validate --repair`) takes the lease before it
writes anything and holds it until it ends; a second job on the same `--out` is refused with one
line (OutputBusyError, exit 2) before Ray starts. Readers (`stats`, `validate`, the loader) never
look at the lease. The lease is the file `LEASE_PATH` (`.mpigen-lease.json`) at the dataset root,
JSON: `token` (random, this holder), `host`, `boot_id`, `pid`, `pid_start` (clock ticks since boot),
`started_at` and `heartbeat_at` (Unix seconds), `argv`.

**Local folders** (and file:// URLs): the holder keeps an exclusive `flock` on the lease file for
its whole run; the kernel drops it when the process dies, however it dies (kill -9 included). A
contender that cannot get the flock is refused. One that gets it while the file still names an
owner takes over when that owner is stale: on this host (same hostname and boot id), a pid that
is gone or now belongs to a process with another start time; on another host (a shared
filesystem whose flock may not reach across machines), a heartbeat older than `ttl_s`.
The file is deleted at release.

**Object stores** (s3://, gs://, memory://...): no locks, so the lease is an object created with
`fs.pipe_file(key, data, mode="create")`. s3fs sends `If-None-Match: *` (an atomic
create-if-absent on AWS S3 and S3-compatible stores that implement it, moto included); fsspec's
default for other backends checks `exists` then writes, which leaves a race window of one
round trip between two jobs that start within it. A present lease object is stale when its
heartbeat is older than `ttl_s` or it names a dead pid on this host; a stale one is re-read,
deleted and created anew. Two contenders that take over the *same* stale lease at the same moment
can both succeed (the window between the re-read and the delete, milliseconds): every heartbeat
reads the object back, and a holder that finds another token there has lost the lease; it stops
the job (KeyboardInterrupt in the main thread: Ray is shut down, committed shards stay committed,
and `--resume` continues later).

The heartbeat (every `heartbeat_s`) rewrites `heartbeat_at`; clocks of hosts sharing an output
must agree to well within `ttl_s - heartbeat_s`.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass

from core.errors import UsageError

from schemas.storage import Location

#: The lease file / object, relative to the dataset root (a dot name: not part of the dataset).
LEASE_PATH = ".mpigen-lease.json"
#: Seconds between heartbeats.
HEARTBEAT_S = 10.0
#: A lease whose heartbeat is older than this [s] is stale (owners on other hosts, object stores).
TTL_S = 120.0


class OutputBusyError(UsageError):
    """Another live job holds the writer lease of this output."""


class OutputNotWritableError(UsageError):
    """The output location cannot be created or written (a file, under a file, no permission)."""


@dataclass(frozen=True)
class LeaseOwner:
    """Who holds a lease (the JSON content of the lease file)."""

    token: str
    host: str
    boot_id: str
    pid: int
    pid_start: int | None
    started_at: float
    heartbeat_at: float
    argv: str = ""

    def dumps(self) -> bytes:
        return json.dumps(asdict(self), sort_keys=True).encode()

    @classmethod
    def loads(cls, data: bytes) -> LeaseOwner | None:
        """The owner in `data`, or None when it is empty or unreadable (a half-written file)."""
        try:
            d = json.loads(data)
            return cls(token=str(d["token"]), host=str(d["host"]), boot_id=str(d.get("boot_id", "")),
                       pid=int(d["pid"]), pid_start=None if d.get("pid_start") is None else int(d["pid_start"]),
                       started_at=float(d["started_at"]), heartbeat_at=float(d["heartbeat_at"]),
                       argv=str(d.get("argv", "")))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            return None

    def describe(self) -> str:
        since = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started_at))
        return f"pid {self.pid} on {self.host}, since {since}"


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id", encoding="ascii") as f:
            return f.read().strip()
    except OSError:
        return ""


def pid_start_time(pid: int) -> int | None:
    """Start time of a live process in clock ticks since boot; None if there is none (or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        if sys.platform.startswith("linux"):
            return None
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return -1  # alive, start time unknown (not Linux)
    if fields and fields[0] == b"Z":
        return None
    return int(fields[19])


def _me(token: str, now: float) -> LeaseOwner:
    pid = os.getpid()
    return LeaseOwner(token=token, host=socket.gethostname(), boot_id=_boot_id(), pid=pid,
                      pid_start=pid_start_time(pid), started_at=now, heartbeat_at=now,
                      argv=" ".join(sys.argv)[:300])


def stale_reason(owner: LeaseOwner, *, ttl_s: float, now: float | None = None) -> str | None:
    """Why `owner`'s lease is stale (None: it may be live).

    Same host (hostname and boot id): stale exactly when its process is gone (pid absent, or the
    pid now has another start time). Another host: stale when the heartbeat is older than ttl_s.
    """
    now = time.time() if now is None else now
    same_host = owner.host == socket.gethostname() and (not owner.boot_id or owner.boot_id == _boot_id())
    if same_host:
        started = pid_start_time(owner.pid)
        if started is None:
            return f"its process {owner.pid} is gone"
        if owner.pid_start is not None and started not in (-1, owner.pid_start):
            return f"pid {owner.pid} now belongs to another process"
        return None
    if owner.host == socket.gethostname() and owner.boot_id and owner.boot_id != _boot_id():
        return "its host rebooted"
    age = now - owner.heartbeat_at
    if age > ttl_s:
        return f"no heartbeat for {age:.0f} s (> {ttl_s:.0f} s)"
    return None


class WriterLease:
    """A held writer lease; `release()` (or leaving the `with` block) gives it back.

    Use `WriterLease.acquire(path_or_url)`.
    """

    def __init__(self, location: Location, owner: LeaseOwner, *, heartbeat_s: float, fd: int | None,
                 created: list[str]):
        self.location = location
        self.owner = owner
        self.heartbeat_s = heartbeat_s
        self.lost = False
        self._fd = fd
        self._created = created  # folders this lease created (deepest first), removed if left empty
        self._stop = threading.Event()
        self._sigint = _arm_sigint()
        self._thread = threading.Thread(target=self._beat, name="mpigen-lease-heartbeat", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- acquire
    @classmethod
    def acquire(cls, path_or_url: str | os.PathLike, *, heartbeat_s: float = HEARTBEAT_S, ttl_s: float = TTL_S,
                storage_options: dict | None = None, log=None) -> WriterLease:
        """Take the lease of an output location (creating the folder if needed).

        Args:
            path_or_url: the dataset root (folder or fsspec URL).
            heartbeat_s: seconds between heartbeats.
            ttl_s: age [s] after which a heartbeat-only lease (other host, object store) is stale.
            storage_options: fsspec options.
            log: callable for one-line messages (a stale lease taken over).

        Raises:
            OutputBusyError: another live job holds it.
            OutputNotWritableError: the location is a file, under a file, or not writable.
        """
        if not 0 < heartbeat_s < ttl_s:
            raise ValueError(f"heartbeat_s must be in (0, ttl_s), got {heartbeat_s!r} (ttl_s {ttl_s!r})")
        log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        location = Location(path_or_url, storage_options)
        token = uuid.uuid4().hex
        if location.is_local:
            created = _make_root(location)
            try:
                fd, owner = _acquire_local(location, token, ttl_s, log)
            except BaseException:
                _remove_empty(created)
                raise
            return cls(location, owner, heartbeat_s=heartbeat_s, fd=fd, created=created)
        owner = _acquire_object(location, token, ttl_s, log)
        return cls(location, owner, heartbeat_s=heartbeat_s, fd=None, created=[])

    # ---------------------------------------------------------------- heartbeat
    def _write(self, owner: LeaseOwner) -> None:
        data = owner.dumps()
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, data, 0)
            os.fsync(self._fd)
        else:
            self.location.fs.pipe_file(self.location.path(LEASE_PATH), data)

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            try:
                if self._fd is None:  # object store: read back first (a racing takeover)
                    current = LeaseOwner.loads(self.location.read_bytes(LEASE_PATH))
                    if current is None or current.token != self.owner.token:
                        self._lose(current)
                        return
                self.owner = LeaseOwner(**{**asdict(self.owner), "heartbeat_at": time.time()})
                self._write(self.owner)
            except (OSError, FileNotFoundError):
                continue  # a transient storage error: the next beat retries

    def _lose(self, current: LeaseOwner | None) -> None:
        import _thread

        self.lost = True
        who = current.describe() if current is not None else "nobody (the lease object is gone)"
        print(f"mpigen: lost the writer lease of {self.location.url} to {who}; stopping this job "
              f"(committed shards are kept; `--resume` later)", file=sys.stderr, flush=True)
        _thread.interrupt_main()

    # ---------------------------------------------------------------- release
    def release(self) -> None:
        """Stop the heartbeat and give the lease back (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=30)
        _disarm_sigint(self._sigint)
        if self._fd is not None:
            try:
                os.remove(self.location.path(LEASE_PATH))
            except OSError:
                pass
            os.close(self._fd)  # drops the flock
            self._fd = None
            _remove_empty(self._created)
        elif not self.lost:
            try:
                current = LeaseOwner.loads(self.location.read_bytes(LEASE_PATH))
                if current is not None and current.token == self.owner.token:
                    self.location.fs.rm(self.location.path(LEASE_PATH))
            except (OSError, FileNotFoundError):
                pass

    def __enter__(self) -> WriterLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _make_root(location: Location) -> list[str]:
    """Create the dataset folder (and missing parents); return the folders created, deepest first."""
    root = location.root
    if os.path.exists(root) and not os.path.isdir(root):
        raise OutputNotWritableError(f"--out {location.url} is a file, not a folder; choose another --out")
    missing, p = [], root
    while not os.path.exists(p):
        missing.append(p)
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    if os.path.exists(p) and not os.path.isdir(p):
        raise OutputNotWritableError(f"--out {location.url} is under {p}, which is a file; choose another --out")
    try:
        os.makedirs(root, exist_ok=True)
    except NotADirectoryError:
        raise OutputNotWritableError(f"--out {location.url} is under a file; choose another --out") from None
    except PermissionError as exc:
        raise OutputNotWritableError(f"--out {location.url} cannot be created: {exc.strerror} "
                                     f"({exc.filename})") from None
    except OSError as exc:
        raise OutputNotWritableError(f"--out {location.url} cannot be created: {exc.strerror}") from None
    return missing


def _remove_empty(folders: list[str]) -> None:
    for d in folders:
        try:
            os.rmdir(d)
        except OSError:
            return


def _acquire_local(location: Location, token: str, ttl_s: float, log) -> tuple[int, LeaseOwner]:
    import fcntl

    path = location.path(LEASE_PATH)
    for _ in range(20):  # retry only when the file was replaced under us (a release in between)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except PermissionError as exc:
            raise OutputNotWritableError(f"--out {location.url} is not writable: {exc.strerror}") from None
        except OSError as exc:
            raise OutputNotWritableError(f"--out {location.url}: cannot create {LEASE_PATH}: {exc.strerror}") from None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                owner = LeaseOwner.loads(os.pread(fd, 65536, 0))
                raise _busy(location, owner) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # released and deleted between our open and our flock: try again
                os.close(fd)
                continue
            previous = LeaseOwner.loads(os.pread(fd, 65536, 0))
            if previous is not None:
                reason = stale_reason(previous, ttl_s=ttl_s)
                if reason is None and previous.host != socket.gethostname():
                    raise _busy(location, previous)
                if reason is None:  # same host, live process, yet no flock: be safe, refuse
                    raise _busy(location, previous)
                log(f"taking over the stale writer lease of {location.url} ({previous.describe()}: {reason})")
            owner = _me(token, time.time())
            data = owner.dumps()
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
            os.fsync(fd)
            return fd, owner
        except BaseException:
            try:
                os.close(fd)
            except OSError:
                pass
            raise
    raise OutputBusyError(f"--out {location.url}: the writer lease keeps changing hands; another job is "
                          f"starting there")


def _busy(location: Location, owner: LeaseOwner | None) -> OutputBusyError:
    who = owner.describe() if owner is not None else "another job"
    return OutputBusyError(f"--out {location.url} is being written by {who} (lease {LEASE_PATH}); "
                           f"wait for it to finish or choose another --out")


def _acquire_object(location: Location, token: str, ttl_s: float, log) -> LeaseOwner:
    fs, key = location.fs, location.path(LEASE_PATH)
    for _ in range(3):
        owner = _me(token, time.time())
        try:
            fs.pipe_file(key, owner.dumps(), mode="create")
        except FileExistsError:
            pass
        except PermissionError as exc:
            raise OutputNotWritableError(f"--out {location.url} is not writable: {exc}") from None
        else:
            current = LeaseOwner.loads(location.read_bytes(LEASE_PATH))  # read back
            if current is not None and current.token == token:
                return owner
            raise _busy(location, current)
        try:
            previous = LeaseOwner.loads(location.read_bytes(LEASE_PATH))
        except FileNotFoundError:
            continue  # released meanwhile: try to create again
        if previous is None:
            raise _busy(location, None)
        reason = stale_reason(previous, ttl_s=ttl_s)
        if reason is None:
            raise _busy(location, previous)
        again = LeaseOwner.loads(location.read_bytes(LEASE_PATH))
        if again != previous:
            raise _busy(location, again)
        log(f"taking over the stale writer lease of {location.url} ({previous.describe()}: {reason})")
        fs.rm(key)
    raise OutputBusyError(f"--out {location.url}: the writer lease keeps changing hands; another job is "
                          f"starting there")


def holds_writer_lease(run):
    """Decorator: `run(config, ...)` holds the writer lease of `config.output` while it runs."""

    @functools.wraps(run)
    def wrapper(config, *args, **kwargs):
        lease = WriterLease.acquire(config.output, log=kwargs.get("log"),
                                    storage_options=dict(getattr(config, "storage_options", None) or {}) or None)
        try:
            return run(config, *args, **kwargs)
        finally:
            lease.release()

    return wrapper


def _arm_sigint():
    """A lost lease stops the job by interrupting the main thread (`_thread.interrupt_main`), which
    does nothing while SIGINT is ignored or default — as in a driver started with `nohup … &` (a
    non-interactive shell's background jobs ignore SIGINT). Install Python's handler for the lease's
    lifetime then (main thread only); returns the handler to restore, or None if nothing changed."""
    if threading.current_thread() is not threading.main_thread():
        return None
    old = signal.getsignal(signal.SIGINT)
    if callable(old):
        return None
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return old


def _disarm_sigint(old) -> None:
    """Restore the SIGINT disposition `_arm_sigint` replaced (main thread only)."""
    if old is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, old)
