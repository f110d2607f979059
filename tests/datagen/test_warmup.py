"""`mpigen warmup`: a cold numba cache is filled once, and a later process only loads from it.

Each run is a fresh process with its own `NUMBA_CACHE_DIR` (numba then ignores the in-tree
`__pycache__`), so the first one really compiles, whatever this machine has cached already.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from mpigen.cli import _run


def _warmup(cache_dir, *args) -> tuple[int, int, int, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    proc = subprocess.run([sys.executable, "-m", "mpigen", "warmup", *args], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r"(\d+) numba kernels, (\d+) signatures compiled, (\d+) loaded from the cache", proc.stdout)
    assert m, proc.stdout
    return int(m[1]), int(m[2]), int(m[3]), proc.stdout


@pytest.mark.slow
def test_warmup_compiles_once_then_loads(tmp_path):
    config = tmp_path / "job.yaml"
    config.write_text("scenes: {mix: {tabletop/neutral: 1.0}, candidates_per_set: 1, max_pairs: 1}\n")
    kernels, compiled, loaded, out = _warmup(tmp_path / "numba", "--config", str(config), "--expert", "hybrid")
    assert "warmed 1 scene entries x 1 experts (hybrid)" in out
    assert compiled > 0 and loaded == 0 and kernels > 0
    assert any((tmp_path / "numba").rglob("*.nbi"))  # numba's index files, one per cached kernel
    _, compiled2, loaded2, _ = _warmup(tmp_path / "numba", "--config", str(config), "--expert", "hybrid")
    assert compiled2 == 0 and loaded2 > 0


def test_warmup_refuses_a_bad_config(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert _run(["warmup", "--config", str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read job config" in err[0], err
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenes: {mix: {kitchen/neutral: 1.0}}\n")
    assert _run(["warmup", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scenes.mix" in err[0], err


def test_a_cold_warm_up_is_reported_once_it_is_done():
    from concurrent.futures import Future

    from datagen.local_solver import COLD_WARMUP_S, LocalSolver

    def solver(result=None, exc=None):
        s = LocalSolver.__new__(LocalSolver)  # the rule alone: no child process
        s.warm = Future()
        if exc is not None:
            s.warm.set_exception(exc)
        elif result is not None:
            s.warm.set_result(result)
        return s

    assert solver().cold_cache_hint() is None  # still warming up
    assert solver(0.8).cold_cache_hint() is None
    assert solver(COLD_WARMUP_S).cold_cache_hint() is None
    assert solver(exc=RuntimeError("no child")).cold_cache_hint() is None
    hint = solver(23.4).cold_cache_hint()
    assert "23 s" in hint and "mpigen warmup" in hint


def test_a_mix_entry_whose_scenes_are_all_rejected_is_reported(tmp_path, capsys):
    """Dressers of at least 9 drawers never fit (too_many_cuboids / no layout): the entry is
    reported as missed, nothing is solved, and the command still succeeds."""
    from datagen.config import JobConfig
    from datagen.warmup import warm_solver

    mapping = {"experts": "global", "scenes": {"mix": {"dresser/neutral": 1.0}, "candidates_per_set": 1,
                                               "max_pairs": 1, "types": {"dresser": {"min_drawers": 9}}}}
    report = warm_solver(JobConfig.from_mapping(mapping))
    assert report.entries == () and report.missed == ("dresser/neutral",) and report.problems == 0
    config = tmp_path / "job.yaml"
    config.write_text("experts: global\nscenes: {mix: {dresser/neutral: 1.0}, candidates_per_set: 1, max_pairs: 1, "
                      "types: {dresser: {min_drawers: 9}}}\n")
    assert _run(["warmup", "--config", str(config)]) == 0
    out = capsys.readouterr().out
    assert "warmed 0 scene entries x 1 experts (global)" in out
    assert "no scene built for dresser/neutral (4 scenes each, all rejected)" in out
