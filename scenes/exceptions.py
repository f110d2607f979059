"""Errors raised by scenes/. All derive from :class:`core.errors.MpigenError`."""

from __future__ import annotations

from core.errors import MpigenError, UsageError

__all__ = ["ScenesError", "SceneConfigError", "SceneRejected", "CandidatesExhausted"]


class ScenesError(MpigenError):
    """Base class of the errors of scenes/."""


class SceneConfigError(ScenesError, UsageError):
    """A scene config, problem mix or scene/problem type name is invalid (bad user input)."""


class SceneRejected(ScenesError):
    """A generated scene is not acceptable (an expected outcome, recorded, never a bug).

    Attributes:
        reason: a short machine-readable reason, e.g. ``"too_many_cuboids"``, ``"no_candidates"``.
        detail: a human-readable explanation.
    """

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        self.detail = detail
        super().__init__(f"scene rejected ({reason}){': ' + detail if detail else ''}")


class CandidatesExhausted(SceneRejected):
    """Not enough collision-free start/target candidates could be found in a scene."""
