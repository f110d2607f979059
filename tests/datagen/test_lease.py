"""The writer lease of an output location: a second live job is refused (one line, exit 2, nothing
written, before Ray starts), readers stay readable, a lease left by a SIGKILLed job is taken over,
object stores (memory://, and S3 through a local moto server) get the same behaviour."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from datagen.lease import LEASE_PATH, LeaseOwner, OutputBusyError, WriterLease, stale_reason
from mpigen.cli import _run

GOLDEN = Path(__file__).resolve().parents[1] / "artifacts" / "golden_v1"

HOLDER = """
import sys, time
from datagen.lease import WriterLease
lease = WriterLease.acquire(sys.argv[1], heartbeat_s=0.5, ttl_s=5.0)
print("HELD", flush=True)
time.sleep(600)
"""


def _holder(path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "HELD"
    return p


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.wait()


def _tree(path: Path) -> dict[str, bytes]:
    return {str(f.relative_to(path)): f.read_bytes() for f in sorted(path.rglob("*")) if f.is_file()
            and f.name != LEASE_PATH}


def test_second_job_on_a_held_output_is_refused_before_anything(tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(GOLDEN, ds)
    before = _tree(ds)
    holder = _holder(ds)
    try:
        for extra in ([], ["--resume"]):
            t0 = time.monotonic()
            code = _run(["generate", "--num-problems", "4", "--expert", "global", "--out", str(ds), "--no-progress",
                         *extra])
            err = capsys.readouterr().err.strip().splitlines()
            assert code == 2, err
            assert len(err) == 1 and "is being written by pid" in err[0] and str(holder.pid) in err[0], err
            assert time.monotonic() - t0 < 20
        import ray

        assert not ray.is_initialized()  # refused before Ray started
        assert _tree(ds) == before  # nothing written
        # readers do not care about the lease
        assert _run(["validate", str(ds), "--sample", "0"]) == 0
        assert capsys.readouterr().out.strip().endswith("OK")
        assert _run(["stats", str(ds), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["problems"] == 12
    finally:
        _stop(holder)


def test_lease_of_a_killed_job_is_taken_over(tmp_path):
    holder = _holder(tmp_path)
    with pytest.raises(OutputBusyError):
        WriterLease.acquire(tmp_path)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (tmp_path / LEASE_PATH).exists()  # kill -9: nothing cleaned up
    said = []
    with WriterLease.acquire(tmp_path, log=said.append) as lease:
        assert lease.owner.pid == os.getpid()
        assert said and f"pid {holder.pid}" in said[0] and "is gone" in said[0]
        again = LeaseOwner.loads((tmp_path / LEASE_PATH).read_bytes())
        assert again.token == lease.owner.token
    assert not (tmp_path / LEASE_PATH).exists()  # released


def test_one_process_cannot_hold_it_twice_and_release_frees_it(tmp_path):
    lease = WriterLease.acquire(tmp_path)
    with pytest.raises(OutputBusyError):
        WriterLease.acquire(tmp_path)
    lease.release()
    lease.release()  # idempotent
    WriterLease.acquire(tmp_path).release()


def test_fresh_output_created_and_removed_again_when_left_empty(tmp_path):
    out = tmp_path / "a" / "b" / "ds"
    with WriterLease.acquire(out):
        assert out.is_dir()
    assert not (tmp_path / "a").exists()


def test_heartbeat_expiry_decides_for_other_hosts(tmp_path):
    now = time.time()
    other = LeaseOwner(token="t", host="elsewhere-" + socket.gethostname(), boot_id="x", pid=1, pid_start=1,
                       started_at=now - 1000, heartbeat_at=now - 1.0)
    assert stale_reason(other, ttl_s=60, now=now) is None
    assert "no heartbeat" in stale_reason(other, ttl_s=60, now=now + 120)
    # a lease file naming a live owner on another host (flock not shared across hosts) is respected
    (tmp_path / LEASE_PATH).write_bytes(other.dumps())
    with pytest.raises(OutputBusyError, match="elsewhere-"):
        WriterLease.acquire(tmp_path, ttl_s=60)
    old = LeaseOwner(**{**json.loads(other.dumps()), "heartbeat_at": now - 600})
    (tmp_path / LEASE_PATH).write_bytes(old.dumps())
    said = []
    WriterLease.acquire(tmp_path, ttl_s=60, log=said.append).release()
    assert "no heartbeat for" in said[0]


def test_heartbeat_is_written(tmp_path):
    with WriterLease.acquire(tmp_path, heartbeat_s=0.2, ttl_s=5) as lease:
        first = LeaseOwner.loads((tmp_path / LEASE_PATH).read_bytes()).heartbeat_at
        time.sleep(0.7)
        later = LeaseOwner.loads((tmp_path / LEASE_PATH).read_bytes()).heartbeat_at
        assert later > first and not lease.lost


def test_object_store_lease_memory_fs():
    url = f"memory://lease-test-{os.getpid()}/ds"
    a = WriterLease.acquire(url)
    with pytest.raises(OutputBusyError):
        WriterLease.acquire(url)
    a.release()
    b = WriterLease.acquire(url)
    b.release()
    # a stale object (a dead owner elsewhere) is taken over
    import fsspec

    fs = fsspec.filesystem("memory")
    stale = LeaseOwner(token="dead", host="gone-host", boot_id="", pid=1, pid_start=None,
                       started_at=0.0, heartbeat_at=0.0)
    fs.pipe_file(f"/lease-test-{os.getpid()}/ds/{LEASE_PATH}", stale.dumps())
    said = []
    WriterLease.acquire(url, log=said.append).release()
    assert "no heartbeat" in said[0]


@pytest.mark.parametrize("sigint", ["python", "ignored"])
def test_object_store_lease_loses_to_a_racing_takeover(sigint):
    """Every heartbeat reads the lease back: a holder whose object now names another token stops —
    also when the process started with SIGINT ignored (`nohup mpigen generate … &`)."""
    import signal

    before = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler if sigint == "python" else signal.SIG_IGN)
    try:
        _lose_to_a_racing_takeover(f"memory://lease-race-{os.getpid()}-{sigint}/ds")
        assert signal.getsignal(signal.SIGINT) == (signal.default_int_handler if sigint == "python" else signal.SIG_IGN)
    finally:
        signal.signal(signal.SIGINT, before)


def _lose_to_a_racing_takeover(url: str) -> None:
    lease = WriterLease.acquire(url, heartbeat_s=0.2, ttl_s=5)
    import fsspec

    fs = fsspec.filesystem("memory")
    thief = LeaseOwner(token="thief", host="h2", boot_id="", pid=7, pid_start=None, started_at=time.time(),
                       heartbeat_at=time.time())
    fs.pipe_file(f"/{url[len('memory://'):]}/{LEASE_PATH}", thief.dumps())
    interrupted = False
    try:  # the heartbeat interrupts the main thread; short sleeps let the interrupt land at once
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            time.sleep(0.05)
    except KeyboardInterrupt:
        interrupted = True
    assert interrupted and lease.lost
    lease.release()
    assert LeaseOwner.loads(fs.cat_file(f"/{url[len('memory://'):]}/{LEASE_PATH}")).token == "thief"


@pytest.fixture()
def moto_s3():
    moto = Path(sys.executable).parent / "moto_server"
    if not moto.exists():
        pytest.skip("moto_server is not installed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.Popen([str(moto), "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert p.poll() is None and time.monotonic() < deadline, "moto_server did not start"
                time.sleep(0.2)
        import s3fs

        opts = {"endpoint_url": f"http://127.0.0.1:{port}", "key": "k", "secret": "s"}
        s3fs.S3FileSystem(**opts).mkdir("lease-bucket")
        yield opts
    finally:
        p.terminate()
        p.wait(timeout=30)


def test_object_store_lease_s3_conditional_create(moto_s3):
    url = "s3://lease-bucket/ds"
    a = WriterLease.acquire(url, storage_options=moto_s3)
    with pytest.raises(OutputBusyError, match=f"pid {os.getpid()}"):
        WriterLease.acquire(url, storage_options=moto_s3)
    import s3fs

    fs = s3fs.S3FileSystem(**moto_s3)
    with pytest.raises(FileExistsError):  # the create-if-absent the lease relies on
        fs.pipe_file(f"lease-bucket/ds/{LEASE_PATH}", b"{}", mode="create")
    a.release()
    assert not fs.exists(f"lease-bucket/ds/{LEASE_PATH}")
    WriterLease.acquire(url, storage_options=moto_s3).release()
