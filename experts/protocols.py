"""The interfaces that several experts share, written down as small Protocols (as mink's Task/Limit).

An expert is any class registered in :mod:`experts.registry` that satisfies :class:`Expert`;
datagen/ and ``mpigen plan`` call nothing else of it. The problem types are scenes/'s value objects
(:class:`scenes.problem.PlanningProblem`, :class:`scenes.problem.ProblemPair`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # types only: importing experts/ must not import scenes/ at run time
    from experts.result import ExpertOutcome
    from scenes.problem import PlanningProblem, ProblemPair

__all__ = ["Expert", "ExpertConfig"]


@runtime_checkable
class ExpertConfig(Protocol):
    """A frozen, self-validating dataclass; ``with_budget`` returns a copy with another planner budget."""

    def with_budget(self, budget_s: float) -> "ExpertConfig":
        """A copy whose planner budget is `budget_s` [s] (iteration budgets scaled alike)."""
        ...


@runtime_checkable
class Expert(Protocol):
    """A motion-planning expert: one problem (or a forward/backward pair) in, verified outcomes out.

    Contract: the returned trajectory, when present, has passed :func:`experts.verify.verify`;
    expected failures are outcomes with error codes (experts/result.py), never exceptions; the same
    problem and rng state give the same outcome (iterations termination).
    """

    def solve(self, problem: "PlanningProblem", rng: np.random.Generator,
              direction: str = "forward") -> "ExpertOutcome":
        """Plan `problem` (50 × 7 trajectory [rad] or error codes)."""
        ...

    def solve_pair(self, pair: "ProblemPair", rng: np.random.Generator) -> tuple["ExpertOutcome", "ExpertOutcome"]:
        """Plan both directions of `pair`: (forward, backward)."""
        ...
