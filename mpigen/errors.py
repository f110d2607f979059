"""The root of every exception mpigen raises on purpose."""


class MpigenError(Exception):
    """Base class of mpigen's own errors. Bad user input raises a subclass of this (or ValueError)."""


class UsageError(MpigenError, ValueError):
    """Bad input from a user: the CLI prints its message on one line and exits with code 2."""
