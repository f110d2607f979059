"""The root of every exception mpigen raises on purpose (the lowest package: it imports nothing)."""

from __future__ import annotations

__all__ = ["InternalError", "MpigenError", "UsageError"]


class MpigenError(Exception):
    """Base class of mpigen's own errors. Bad user input raises a subclass of this (or ValueError)."""


class UsageError(MpigenError, ValueError):
    """Bad input from a user: the CLI prints its message on one line and exits with code 2."""


class InternalError(MpigenError, RuntimeError):
    """A broken invariant inside mpigen (a bug): the message starts with ``Internal error:``."""
