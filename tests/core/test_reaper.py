"""core.local_ray's reaper: when the driver's pipe closes it SIGTERMs the processes it was given,
lets those that clean up on SIGTERM finish, and SIGKILLs what is still alive after the grace."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from core.local_ray import REAP_GRACE_S, _start_time

# a process that needs a moment to clean up on SIGTERM (as the solver zygote removes its socket)
CLEANS_UP = """
import signal, sys, time
def bye(*_):
    time.sleep(0.3)
    open(sys.argv[1], "w").write("cleaned")
    sys.exit(0)
signal.signal(signal.SIGTERM, bye)
open(sys.argv[1] + ".ready", "w").write("")
while True:
    time.sleep(0.05)
"""
# a process that ignores SIGTERM
STUBBORN = """
import signal, sys, time
signal.signal(signal.SIGTERM, signal.SIG_IGN)
open(sys.argv[1] + ".ready", "w").write("")
while True:
    time.sleep(0.05)
"""


def _start(code: str, marker: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", code, str(marker)])
    deadline = time.monotonic() + 30
    while not Path(str(marker) + ".ready").exists():
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.02)
    return proc


def test_the_reaper_lets_a_clean_up_finish_and_kills_what_ignores_sigterm(tmp_path):
    gentle, stubborn = _start(CLEANS_UP, tmp_path / "gentle"), _start(STUBBORN, tmp_path / "stubborn")
    targets = [f"{p.pid}:{_start_time(p.pid)}" for p in (gentle, stubborn)]
    reaper = subprocess.Popen([sys.executable, "-m", "core.local_ray", *targets], stdin=subprocess.PIPE)
    time.sleep(0.2)
    t0 = time.monotonic()
    reaper.stdin.close()  # the driver's end: it died
    assert gentle.wait(timeout=10) == 0  # ended by its own handler, not SIGKILL
    assert (tmp_path / "gentle").read_text() == "cleaned"
    assert stubborn.wait(timeout=REAP_GRACE_S + 10) == -9  # SIGKILL after the grace
    assert time.monotonic() - t0 >= REAP_GRACE_S - 0.1
    assert reaper.wait(timeout=10) == 0
