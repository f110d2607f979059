"""A real two-node Ray cluster on 127.0.0.1 for the datagen fault tests.

Each node is a foreground `ray start --block` process started (and stopped) here, so the test
only ever signals processes it started: SIGTERM to its own `ray start` processes (which stop
their raylets and workers), SIGKILL to their process groups if that hangs.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import json
import time
from dataclasses import dataclass
from typing import Callable
from pathlib import Path

import pytest

from core.local_ray import process_cmdline

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def committed_shards(out: Path) -> int:
    """Shards committed in the manifest of a local dataset (0 before the first commit)."""
    try:
        return len(json.loads((Path(out) / "manifest.json").read_text())["shards"])
    except (OSError, ValueError, KeyError):
        return 0


def wait_committed(proc: subprocess.Popen, committed: Callable[[], int], n: int = 1, timeout: float = 240) -> None:
    """Wait until `committed()` reaches `n` while the driver `proc` runs (fails if it ends first)."""
    deadline = time.monotonic() + timeout
    while committed() < n:
        assert proc.poll() is None, proc.stdout.read()
        assert time.monotonic() < deadline, "no shard committed in time"
        time.sleep(0.2)


def kill_after_commits(proc: subprocess.Popen, committed: Callable[[], int], n: int = 1,
                       timeout: float = 240) -> int:
    """SIGKILL the driver `proc` once `n` shards are committed; returns how many were committed."""
    try:
        wait_committed(proc, committed, n, timeout)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    return committed()


def children_map() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        out.setdefault(ppid, []).append(int(d))
    return out


def descendants(pid: int) -> list[int]:
    kids = children_map()
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for c in kids.get(p, []):
            out.append(c)
            todo.append(c)
    return out



@dataclass
class Cluster:
    address: str
    head: subprocess.Popen
    worker: subprocess.Popen
    temp_dir: str

    def worker_node_task_pids(self) -> list[int]:
        """Ray worker processes (titles 'ray::...') of the second node, and their solver children."""
        return [p for p in descendants(self.worker.pid)
                if process_cmdline(p).startswith("ray::") or "datagen.solver" in process_cmdline(p)]


def _alive_nodes(address: str) -> int:
    r = subprocess.run([str(BIN / "ray"), "status", "--address", address], capture_output=True, text=True,
                       timeout=60)
    if r.returncode != 0:
        return 0
    text = r.stdout
    active = text.split("Active:", 1)[1].split("Pending:", 1)[0] if "Active:" in text else ""
    return sum(1 for line in active.splitlines() if "node_" in line)


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(p.pid, signal.SIGKILL)  # the group this fixture created (start_new_session)
    except (ProcessLookupError, PermissionError):
        pass
    p.wait()


@pytest.fixture(scope="session")
def ray_cluster():
    """Head + one worker node, 1 CPU each, loopback only."""
    temp_dir = tempfile.mkdtemp(prefix="mpgr", dir="/tmp")  # short: Ray's socket paths must stay < 108 chars
    port = free_port()
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    common = ["--block", "--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    log = open(os.path.join(temp_dir, "cluster.log"), "ab")
    head = subprocess.Popen([str(BIN / "ray"), "start", "--head", f"--port={port}", "--include-dashboard=false",
                             f"--temp-dir={temp_dir}", *common],
                            stdout=log, stderr=log, env=env, start_new_session=True)
    address = f"127.0.0.1:{port}"
    worker = None
    try:
        deadline = time.monotonic() + 120
        while _alive_nodes(address) < 1:
            assert head.poll() is None and time.monotonic() < deadline, "ray head did not start"
            time.sleep(1)
        worker = subprocess.Popen([str(BIN / "ray"), "start", f"--address={address}", *common],
                                  stdout=log, stderr=log, env=env, start_new_session=True)
        while _alive_nodes(address) < 2:
            assert worker.poll() is None and time.monotonic() < deadline, "ray worker node did not join"
            time.sleep(1)
        yield Cluster(address=address, head=head, worker=worker, temp_dir=temp_dir)
    finally:
        for p in (worker, head):
            if p is not None:
                _stop(p)
        log.close()
