"""Errors raised by datagen/ (all derive from core.errors.MpigenError)."""

from __future__ import annotations

from core.errors import MpigenError, UsageError


class DatagenError(MpigenError):
    """A generation job failed for a reason other than bad input."""


class JobConfigError(UsageError):
    """A malformed job config; the message names the field (dotted path) and what is valid."""


class SolverProcessError(DatagenError):
    """The solver child process broke its protocol (a bug, not a planning failure)."""
