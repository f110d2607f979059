"""The CLI's view of the error root; the types live in the lowest package, core/ (kept here for
backwards compatibility: ``from mpigen.errors import UsageError`` still works)."""

from core.errors import InternalError, MpigenError, UsageError

__all__ = ["InternalError", "MpigenError", "UsageError"]
