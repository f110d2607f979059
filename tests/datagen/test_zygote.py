"""The solver zygote (datagen.zygote): solver children forked warm from one process answer exactly
as spawned ones, are killed and replaced like them, die with their client, and a zygote that is
gone means spawned children again. Real solver processes, real scenes, real OMPL; no Ray here
(tests/datagen/test_scheduling.py runs whole jobs with and without it)."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time

import pytest

from datagen.config import JobConfig
from datagen.protocol import FrameEOF
from datagen.tasks import SolverProcess, WorkItem, solve_items
from datagen.zygote import SolverZygote, fork_solver, start_zygote
from schemas.ids import problem_id
from tests.datagen.test_solver_kills import _same_arrays, _strip

pytestmark = pytest.mark.slow

JOB = {
    "num_scenes": 2, "experts": "global", "seed": 11, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 2},
}
ITEMS = [WorkItem(0, 0, 4), WorkItem(1, 0, 4)]


def _config(**changes) -> dict:
    return JobConfig.from_mapping(dict(JOB, **changes)).to_dict()


def _alive(pid: int) -> bool:
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return False
    try:
        return not select.select([fd], [], [], 0)[0]
    finally:
        os.close(fd)


@pytest.fixture(scope="module")
def spawned():
    cfg = _config()
    with SolverProcess(cfg) as sp:
        return solve_items(sp, cfg, ITEMS)


@pytest.fixture()
def zygote():
    z = SolverZygote(_config())
    assert z.wait_ready(300) and z.ready_s > 0
    yield z
    z.close()


def test_forked_children_answer_bit_for_bit_as_spawned_ones(spawned, zygote):
    cfg = _config()
    with SolverProcess(cfg, zygote=zygote.path) as sp:
        forked = solve_items(sp, cfg, ITEMS)
        assert sp.forks == 1 and sp.starts == 1 and sp.restarts == 0
        # forked from the zygote: a child of it, not of this process
        assert open(f"/proc/{sp.proc.pid}/stat").read().split()[3] == str(zygote.proc.pid)
    for a, b in zip(forked, spawned):
        assert a.ok and _strip(a.rows) == _strip(b.rows)
        assert a.trajectories and _same_arrays(a, b)


def test_a_crashed_or_hung_fork_is_killed_and_replaced_by_another_fork(spawned, zygote):
    """A child killed while building (and its replacement killed while starting), then a solve that
    hangs in a C call past the hard timeout: each replacement is forked warm; every row is kept."""
    cfg = _config(debug_kill_scene_builds=[0], problem_timeout_s=5.0,
                  debug_hang_problem_ids=[problem_id(11, 1, spawned[1].pair_indices[0], "forward", "global")])
    with SolverProcess(cfg, zygote=zygote.path) as sp:
        results = solve_items(sp, cfg, ITEMS)
        assert sp.failed_starts == 1 and sp.restarts == 2  # the scene-0 build and the hung solve
        assert sp.forks == 4 and sp.zygote == zygote.path  # the first, two after the build kill, one after the hang
    assert _strip(results[0].rows) == _strip(spawned[0].rows) and results[0].scene_rebuilds == 1
    rows = results[1].rows
    assert [r["error_codes"] for r in rows[:2]] == [["timeout"], ["timeout"]]
    assert _strip(rows[2:]) == _strip(spawned[1].rows[2:])


def test_without_a_zygote_children_are_spawned_again(spawned):
    z = SolverZygote(_config())
    assert z.wait_ready(300)
    path = z.path
    z.close()
    assert not os.path.exists(path)
    cfg = _config()
    with SolverProcess(cfg, zygote=path) as sp:
        results = solve_items(sp, cfg, ITEMS[:1])
        assert sp.forks == 0 and sp.starts == 1 and sp.zygote is None
    assert _strip(results[0].rows) == _strip(spawned[0].rows)


def test_a_zygote_that_dies_warming_up_leaves_clients_to_spawn():
    cfg = _config()
    cfg["experts"] = "nope"  # the zygote's own config check fails: it exits before it is warm
    z = SolverZygote(cfg)
    try:
        assert not z.wait_ready(120) and z.failed
        with pytest.raises((OSError, FrameEOF)):
            fork_solver(z.path, 30)
    finally:
        z.close()


def test_a_forked_child_dies_with_its_client(zygote):
    """A client process that got a fork and is SIGKILLed: the fork ends too (its watchdog sees the
    connection close), as a spawned child dies with its parent."""
    client = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from datagen.zygote import fork_solver; "
         f"r, w, child = fork_solver({zygote.path!r}, 60); print(child.pid, flush=True); time.sleep(600)"],
        stdout=subprocess.PIPE, text=True)
    pid = int(client.stdout.readline())
    assert _alive(pid)
    client.kill()
    client.wait()
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)
    assert zygote.proc.poll() is None  # the zygote lives on for the next client


def test_zygote_only_for_in_process_local_clusters_of_two_workers_or_more():
    def config(**ray):
        return JobConfig.from_mapping(dict(JOB, ray=ray))

    assert config().ray.solver_zygote  # on by default
    assert start_zygote(config(num_cpus=2), "127.0.0.1:6379") is None  # joining a cluster: never
    assert start_zygote(config(num_cpus=2, solver_zygote=False), None) is None
    assert start_zygote(config(num_cpus=1), None) is None
    z = start_zygote(config(num_cpus=2), None)
    try:
        assert isinstance(z, SolverZygote) and os.path.exists(z.path)
    finally:
        z.close()


def test_no_unix_socket_means_no_zygote(tmp_path, monkeypatch):
    """A temporary directory too deep for a Unix socket path (107 bytes): the job goes on without a
    zygote (every solver spawned), nothing left behind."""
    import tempfile

    deep = tmp_path / ("d" * 120)
    deep.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(deep))
    assert start_zygote(JobConfig.from_mapping(dict(JOB, ray={"num_cpus": 2})), None) is None
    assert list(deep.iterdir()) == []


@pytest.mark.ray
def test_a_killed_driver_leaves_no_zygote_and_no_fork_behind(tmp_path):
    """`mpigen generate` on a local cluster (zygote on) SIGKILLed after its first commit: the
    zygote, the forks (the local solver's and the actor's) and Ray are gone within seconds, the
    zygote's socket directory too, and --resume finishes the dataset."""
    import yaml

    from core.local_ray import process_cmdline
    from tests.datagen.conftest import committed_shards, descendants, kill_after_commits

    import glob
    import tempfile

    sockets_before = set(glob.glob(os.path.join(tempfile.gettempdir(), "mpigen-zygote-*")))
    job = dict(JOB, num_scenes=10, scenes_per_shard=1, experts="both",
               ray={"include_dashboard": False, "num_cpus": 2})
    config = tmp_path / "job.yaml"
    config.write_text(yaml.safe_dump(job))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mpigen", "generate", "--config", str(config), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    kinds: dict[int, str] = {}
    deadline = time.monotonic() + 240
    def zygotes() -> int:
        return sum("datagen.zygote" in c for c in kinds.values())

    while (committed_shards(out) < 1 or zygotes() < 3) and proc.poll() is None and time.monotonic() < deadline:
        for q in descendants(proc.pid):  # the forks are the zygote's children: seen while alive
            kinds[q] = kinds.get(q) or process_cmdline(q)
        time.sleep(0.05)
    kill_after_commits(proc, lambda: committed_shards(out))
    tree = set(kinds)
    assert zygotes() >= 3  # the zygote and two forks: the local solver's and the actor's
    deadline = time.monotonic() + 15
    while any(_alive(q) for q in tree):
        assert time.monotonic() < deadline, {q: kinds[q] for q in tree if _alive(q)}
        time.sleep(0.2)
    # the zygote removed its socket and directory on its way out (its death signal is a SIGTERM)
    assert set(glob.glob(os.path.join(tempfile.gettempdir(), "mpigen-zygote-*"))) <= sockets_before
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert committed_shards(out) == 10


def test_local_solver_on_a_zygote_closed_mid_solve_kills_its_fork():
    """The driver's local solver with its child forked from the zygote: close() while that child
    hangs in a solve kills the fork (through its pidfd), starts no replacement and returns at once."""
    from datagen.local_solver import LocalSolver
    from datagen.sharding import ShardAssignment

    cfg = _config(debug_hang_problem_ids=[problem_id(11, 0, k, "forward", "global") for k in range(4)])
    z = SolverZygote(cfg)
    local = LocalSolver(cfg, zygote=z)
    try:
        assert local.warm.result(timeout=300) == z.ready_s > 0  # the zygote's warm-up, not its own
        assert local.sp.forks == 1
        pid = local.sp.proc.pid
        local.submit((ShardAssignment("train-000000", "train", (0,)), ((0, 0, 1),), 1))
        time.sleep(3.0)  # the scene is built, the solve hangs
        assert local.busy and _alive(pid)
        t0 = time.monotonic()
        local.close()
        assert time.monotonic() - t0 < 30
        assert local.sp.proc is None and local.tasks == 0 and local.sp.forks == 1
        deadline = time.monotonic() + 10
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(pid)
    finally:
        local.close()
        z.close()


def _environ(pid: int) -> dict[str, str]:
    with open(f"/proc/{pid}/environ", "rb") as f:
        items = [kv.split(b"=", 1) for kv in f.read().split(b"\0") if b"=" in kv]
    return {k.decode(): v.decode() for k, v in items}


def test_solver_children_run_one_blas_thread_unless_the_user_says_otherwise(monkeypatch, zygote):
    from datagen.tasks import SOLVER_THREAD_LIMITS, solver_env

    outer = os.environ.get("OPENBLAS_NUM_THREADS")  # what the zygote fixture started with
    # the rule: the limits where the environment is silent, the user's value where it is not
    assert solver_env({"OPENBLAS_NUM_THREADS": "4"})["OPENBLAS_NUM_THREADS"] == "4"
    assert {k: solver_env({})[k] for k in SOLVER_THREAD_LIMITS} == SOLVER_THREAD_LIMITS
    # a spawned child and the zygote (whose forks keep its environment) start with it
    for key in SOLVER_THREAD_LIMITS:
        monkeypatch.delenv(key, raising=False)
    with SolverProcess(_config()) as sp:
        sp.start()
        env = _environ(sp.proc.pid)
    assert {k: env.get(k) for k in SOLVER_THREAD_LIMITS} == SOLVER_THREAD_LIMITS
    assert _environ(zygote.proc.pid).get("OPENBLAS_NUM_THREADS") == (outer or "1")
