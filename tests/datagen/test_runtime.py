"""datagen.runtime: the job's own local Ray (never one found through RAY_ADDRESS), every listening
socket of it on the loopback interface, nothing of it left soon after the driver is SIGKILLed, and
an unreachable --address refused in seconds."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from core.local_ray import process_cmdline
from datagen.runtime import RayAddressError, check_address

pytestmark = [pytest.mark.ray]

DRIVER = r"""
import json, os, sys, time
from datagen.config import JobConfig
from datagen.runtime import init_ray

ray, url = init_ray(JobConfig.from_mapping({"num_scenes": 1, "ray": {"num_cpus": 1, **json.loads(sys.argv[1])}}), None)

@ray.remote
def where():
    return os.getpid()

worker = ray.get(where.remote())
import ray._private.node as node
import ray._private.parameter as parameter
import ray._private.services as services
import ray._private.state as state
import ray._private.utils as utils
from datagen.runtime import _registered_then_get_node
gcs, node_id = ray.get_runtime_context().gcs_address, ray.get_runtime_context().get_node_id()
t0 = time.monotonic()
polled = _registered_then_get_node(services, state, services.get_node, gcs, node_id)
print(json.dumps({"gcs": gcs, "worker": worker, "url": url,
                  "params": parameter.RayParams.__name__,
                  "restored": [node.Node.start_api_server.__name__, utils.get_dashboard_dependency_error.__name__,
                               services.get_node.__module__ + "." + services.get_node.__name__],
                  "node_wait": [polled == services.get_node(gcs, node_id), polled.get("node_id") == node_id,
                                time.monotonic() - t0],
                  "optional_deps": "ray.dashboard.optional_deps" in sys.modules}), flush=True)
time.sleep(600)
"""


def _children() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    out.setdefault(int(f.read().rsplit(")", 1)[1].split()[1]), []).append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _descendants(pid: int) -> list[int]:
    kids, out, todo = _children(), [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _listening(pids: list[int]) -> list[tuple[str, int]]:
    """(local address hex, pid) of every LISTEN TCP socket of `pids`."""
    inode_pid = {}
    for p in pids:
        try:
            for fd in os.listdir(f"/proc/{p}/fd"):
                try:
                    link = os.readlink(f"/proc/{p}/fd/{fd}")
                except OSError:
                    continue
                if link.startswith("socket:["):
                    inode_pid[link[8:-1]] = p
        except OSError:
            pass
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                parts = line.split()
                if parts[3] == "0A" and parts[9] in inode_pid:
                    out.append((parts[1].split(":")[0], inode_pid[parts[9]]))
    return out


LOOPBACK = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}


#: Processes a lean local cluster (datagen.runtime.lean_local_ray) does not start.
LEAN_ABSENT = ("log_monitor.py", "autoscaler/_private/monitor.py", "dashboard/dashboard.py")


@pytest.mark.parametrize("ray_section", [{"include_dashboard": True}, {}], ids=["dashboard", "lean"])
def test_own_loopback_cluster_gone_after_driver_sigkill(ray_section):
    """Own cluster on 127.0.0.1 only, gone at once after the driver's SIGKILL; without the dashboard
    (ray.lean_local) it runs no autoscaler monitor, no log monitor and no API server, the driver
    never imports the dashboard's optional dependencies, and init_ray puts Ray's objects back (the
    node wait among them, which answers as Ray's get_node does)."""
    import json

    env = dict(os.environ, RAY_ADDRESS="127.0.0.1:1")  # a plain ray.init() would try to join this
    p = subprocess.Popen([sys.executable, "-c", DRIVER, json.dumps(ray_section)], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line = p.stdout.readline()
        assert line, "the driver did not start its own cluster"
        info = json.loads(line)
        assert info["gcs"].startswith("127.0.0.1:") and info["gcs"] != "127.0.0.1:1"
        assert info["params"] == "RayParams"
        assert info["restored"] == ["start_api_server", "get_dashboard_dependency_error", "ray._private.services.get_node"]
        same, right_node, seconds = info["node_wait"]  # the node wait of lean_local_ray, on a live cluster:
        assert same and right_node and seconds < 5.0  # Ray's answer, at once for a registered node
        assert info["optional_deps"] == bool(ray_section.get("include_dashboard"))
        time.sleep(2)  # agents up
        tree = _descendants(p.pid)
        cmdlines = [process_cmdline(q) for q in tree]
        assert any("gcs_server" in c for c in cmdlines) and any("raylet" in c for c in cmdlines)
        lean = not ray_section.get("include_dashboard")
        for name in LEAN_ABSENT:
            assert any(name in c for c in cmdlines) != lean, (name, cmdlines)
        sockets = _listening(tree + [p.pid])
        assert sockets, "no listening socket found"
        wide = [(a, pid) for a, pid in sockets if a not in LOOPBACK]
        assert not wide, f"sockets on non-loopback interfaces: {wide}"
        assert info["worker"] in tree
        p.send_signal(signal.SIGKILL)
        p.wait()
        deadline = time.monotonic() + 15  # Ray's agents alone linger 60 s
        while any(_alive(q) for q in tree):
            assert time.monotonic() < deadline, [q for q in tree if _alive(q)]
            time.sleep(0.5)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("address", ["127.0.0.1:1", "ray://127.0.0.1:1"])
def test_unreachable_address_fails_fast(address):
    t0 = time.monotonic()
    with pytest.raises(RayAddressError, match="no Ray cluster reachable"):
        check_address(address)
    assert time.monotonic() - t0 < 10


@pytest.mark.parametrize("address", ["127.0.0.1", "host:port", "http://x:1", ":80", "h:0"])
def test_malformed_address(address):
    with pytest.raises(RayAddressError, match="--address must be"):
        check_address(address)
