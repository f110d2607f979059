"""The one stopping rule of both AIT* searches, on sequences of (has_solution, cost), without OMPL."""

from __future__ import annotations

import math

import pytest

from experts.termination import Termination, TerminationRule

NONE = (False, math.inf)


def run(rule: TerminationRule, checks, *, deadline=None, clock=None) -> tuple[int, Termination]:
    """Feed checks until the rule says stop; returns (1-based index of the stopping check, state)."""
    t = Termination(rule, deadline=deadline, clock=clock or (lambda: 0.0))
    for i, (has, cost) in enumerate(checks, start=1):
        if t.check(has, cost):
            return i, t
    return 0, t


def test_stops_on_convergence_patience_after_the_last_improvement():
    rule = TerminationRule(maximum=1000, patience=3, epsilon=0.01)
    costs = [NONE, NONE, (True, 10.0), (True, 9.0), (True, 8.95), (True, 8.95), (True, 8.95), (True, 1.0)]
    stop, t = run(rule, costs)
    # improvements at checks 3 and 4 (8.95 is within 1 % of 9.0): stops 3 checks after 4
    assert stop == 7 and t.improvements == 2 and t.best == 9.0 and t.first == 3


def test_minimum_counts_from_the_start_and_holds_off_convergence():
    rule = TerminationRule(maximum=1000, minimum=10, patience=2)
    stop, _ = run(rule, [(True, 5.0)] * 20)
    assert stop == 10  # converged at check 3, held until the minimum


def test_maximum_stops_with_or_without_solution():
    assert run(TerminationRule(maximum=5, patience=100), [NONE] * 10)[0] == 5
    assert run(TerminationRule(maximum=5, patience=100), [(True, 1.0)] * 10)[0] == 5


def test_give_up_only_while_no_solution():
    rule = TerminationRule(maximum=100, give_up=4, patience=50)
    assert run(rule, [NONE] * 10)[0] == 4
    stop, t = run(rule, [NONE, NONE, (True, 3.0)] + [(True, 3.0)] * 60)
    assert stop == 53 and not t.capped  # found before give_up: runs to convergence


def test_deadline_is_a_cap_and_is_reported():
    ticks = iter(range(100))
    stop, t = run(TerminationRule(maximum=1000, patience=1000), [NONE] * 50, deadline=5.0,
                  clock=lambda: float(next(ticks)))
    assert t.capped and stop == 5  # clock() at construction is 0, checks see 1, 2, ... 5


def test_time_mode_counts_seconds():
    ticks = iter([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    rule = TerminationRule(mode="time", maximum=10.0, patience=0.25)
    stop, t = run(rule, [(True, 2.0)] * 7, clock=lambda: next(ticks))
    assert stop == 4 and t.first == pytest.approx(0.1)  # improved at 0.1 s, stops at 0.4 s ≥ 0.1 + 0.25


def test_bad_rules_are_refused_with_the_field_named():
    with pytest.raises(ValueError, match="iterations, time"):
        TerminationRule(mode="wall")
    with pytest.raises(ValueError, match="patience"):
        TerminationRule(patience=0)
