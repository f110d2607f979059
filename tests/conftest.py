"""Shared test configuration.

OMPL 1.7.0 crashes in interpreter teardown (double free) after planning correctly. A pytest
process that imported it ends through os._exit with pytest's own exit status, after pytest has
written its report, so the status survives.
"""

from __future__ import annotations

import os
import sys

import pytest


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    if "ompl" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        status = getattr(config, "_mpigen_exitstatus", 0)
        os._exit(int(status))


def pytest_sessionfinish(session, exitstatus):
    session.config._mpigen_exitstatus = exitstatus
