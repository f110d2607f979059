"""When an anytime planner stops: the one stopping rule that both experts' AIT* searches use.

The rule (docs/experts.md, "Termination") is a pure function of the sequence of termination checks
OMPL makes, each seeing (has an exact solution?, best cost). Progress is counted in checks
(``mode="iterations"``: deterministic, the default) or in seconds since the start (``mode="time"``).
The search stops at the first check where

1. the wall-clock safety cap `deadline` has passed (the result is then a ``timeout``), or
2. progress ≥ `maximum`, or
3. no exact solution exists yet and progress ≥ `give_up` (when set), or
4. a solution exists, progress ≥ `minimum` (counted from the start) and the best cost has not
   improved by a relative `epsilon` for `patience` (cost convergence).

An improvement is a cost below ``best · (1 − epsilon)``; the first solution is one.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

__all__ = ["TERMINATION_MODES", "Termination", "TerminationRule"]

#: progress units: checks (deterministic) or seconds (load-dependent).
TERMINATION_MODES: tuple[str, ...] = ("iterations", "time")


@dataclass(frozen=True)
class TerminationRule:
    """The stopping rule's parameters, in the units of `mode` (checks or seconds).

    Args:
        mode: "iterations" (progress = number of termination checks) or "time" (seconds).
        maximum: stop here whatever happens (checks or [s]; ``math.inf`` for none).
        minimum: once a solution exists, never stop for convergence before this (from the start).
        patience: stop when the best cost has not improved for this long.
        epsilon: relative cost improvement that counts as progress.
        give_up: stop this long after the start while no exact solution exists (None: at `maximum`).
    """

    mode: str = "iterations"
    maximum: float = math.inf
    minimum: float = 0.0
    patience: float = 500.0
    epsilon: float = 0.01
    give_up: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in TERMINATION_MODES:
            raise ValueError(f"termination mode must be one of {', '.join(TERMINATION_MODES)}, got {self.mode!r}")
        if not self.maximum > 0:
            raise ValueError(f"maximum must be > 0, got {self.maximum!r}")
        for name in ("minimum", "epsilon"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.patience > 0:
            raise ValueError(f"patience must be > 0, got {self.patience!r}")
        if self.give_up is not None and not self.give_up >= 0:
            raise ValueError(f"give_up must be >= 0 or None, got {self.give_up!r}")


class Termination:
    """The state of one search under a :class:`TerminationRule`; ``check`` is OMPL's callback body.

    Args:
        rule: the stopping rule.
        deadline: absolute ``clock()`` value of the wall-clock safety cap (None: no cap).
        clock: the clock [s] (``time.perf_counter``; tests pass their own).

    Attributes (read after the search):
        checks: termination checks made; capped: the safety cap ended the search;
        first: progress at the first exact solution (``math.inf``: none); first_s: the same in
        seconds since the start; best: best cost seen;
        improvements: number of improvements (the first solution counts).
    """

    def __init__(self, rule: TerminationRule, *, deadline: float | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.rule = rule
        self._deadline = deadline
        self._clock = clock
        self._t0 = clock()
        self.checks = 0
        self.capped = False
        self.first = math.inf
        self.first_s = math.inf
        self.best = math.inf
        self.since = 0.0
        self.improvements = 0

    def elapsed(self) -> float:
        """Seconds since the search started."""
        return self._clock() - self._t0

    def check(self, has_solution: bool, cost: float = math.inf) -> bool:
        """One termination check: True when the search must stop now.

        Args:
            has_solution: the problem has an exact solution at this check.
            cost: the best solution's cost (read only when `has_solution`).
        """
        rule = self.rule
        self.checks += 1
        now = self._clock()
        if self._deadline is not None and now >= self._deadline:
            self.capped = True
            return True
        progress = float(self.checks) if rule.mode == "iterations" else now - self._t0
        if progress >= rule.maximum:
            return True
        if not has_solution:
            return rule.give_up is not None and progress >= rule.give_up
        if math.isinf(self.first):
            self.first, self.first_s = progress, now - self._t0
        if cost < self.best * (1.0 - rule.epsilon):
            self.best, self.since = float(cost), progress
            self.improvements += 1
        return progress >= rule.minimum and progress - self.since >= rule.patience
