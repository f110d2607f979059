"""Errors raised by experts/ on purpose. Expected planning failures are *outcomes*, not exceptions."""

from __future__ import annotations

from mpigen.errors import MpigenError, UsageError


class ExpertError(MpigenError):
    """Base class of the errors of experts/."""


class UnknownExpertError(ExpertError, UsageError):
    """An expert name that is not registered; the message lists the registered names."""


class ExpertConfigError(ExpertError, UsageError):
    """An expert configuration field out of range; the message names the field and the value."""


class InfeasibleTargetError(ExpertError):
    """No collision-free IK solution for a target pose (an expert records `no_ik` instead)."""


class PlannerTimeoutError(ExpertError):
    """A solve ran past its hard wall-clock limit (an expert records `timeout` instead)."""


class ProblemFileError(ExpertError, UsageError):
    """A malformed `mpigen plan` problem file; the message names the problem and the field."""
