"""Errors raised by experts/ on purpose. Expected planning failures are *outcomes*, not exceptions."""

from __future__ import annotations

from core.errors import MpigenError, UsageError


class ExpertError(MpigenError):
    """Base class of the errors of experts/."""


class UnknownExpertError(ExpertError, UsageError):
    """An expert name that is not registered; the message lists the registered names."""


class ExpertConfigError(ExpertError, UsageError):
    """An expert configuration field out of range; the message names the field and the value."""


class ProblemFileError(ExpertError, UsageError):
    """A malformed `mpigen plan` problem file; the message names the problem and the field."""
