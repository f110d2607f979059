"""AIT* in the Panda's 7-D joint space through OMPL 1.7.0, with batched edge validation.

Per-state Python callbacks are slow, so a whole edge is checked in one call: the custom
:class:`BatchMotionValidator` (an ``ompl.base.MotionValidator``) discretises the straight segment
at ≤ `resolution_rad` per joint and hands every configuration to the batched validity function at
once, or, given an `edge_check` (robot.collision.spheres.SphereChecker.first_invalid through the
expert), to a fused kernel that stops at the first invalid configuration it meets, visiting them
coarse to fine (the same True/False answer as the batched function; in order where OMPL asks for
the last valid fraction). Single sampled states still go through a ``StateValidityCheckerFn`` (one
configuration each, to `edge_check` too when given).

Termination (:meth:`JointPlanner.plan`), in one of two modes (`termination`):
 - ``"iterations"`` (deterministic): the work is counted in *termination checks*, the calls AIT*
   makes to its termination condition (one per sampled state and one per search iteration, a
   pure function of the seed and the problem). The planner stops at `max_iterations` without an
   exact solution (failure) or after `give_up_iterations`; once one exists, when at least
   `min_iterations` passed and the best cost did not improve by more than the relative `epsilon`
   for `patience_iterations` checks, or at `max_iterations`. The wall clock (`deadline`, and
   `budget_s` when given) is a hard safety cap only: when it fires the result has no path and
   ``hit_deadline`` is set, whatever was found, so the caller records ``timeout`` and never a
   load-dependent path.
 - ``"time"``: the same rules in seconds (`budget_s`, `give_up_s`, `min_time_s`, `patience_s`);
   where the search ends depends on the machine's speed and load.
The check is a Python ``PlannerTerminationConditionFn`` evaluated by the planner between iterations.

Determinism: :meth:`JointPlanner.plan` and :meth:`JointPlanner.shortcut` seed OMPL's global seed
generator (``ompl.util.RNG.setSeed``) before they build the planner or the simplifier, so every OMPL
RNG they create draws the same seeds (verified: re-seeding in the same process after sampling has
started gives the same samples, despite the error OMPL logs, which is silenced). With
``termination="iterations"`` the same seed and problem give the same path, bit for bit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from experts.ompl_spaces import real_vector_space
from experts.termination import TERMINATION_MODES, Termination, TerminationRule
from robot.constants import REAL_JOINT_LIMITS

ValidityFn = Callable[[np.ndarray], np.ndarray]
#: (N, 7) configurations along an edge [rad], in_order -> index of an invalid one or -1 when all are
#: valid (in_order: the first invalid one; else any).
EdgeCheckFn = Callable[[np.ndarray, bool], int]
DOF = 7


def _ompl():
    from ompl import base as ob, geometric as og, util as ou

    return ob, og, ou


def state_to_array(state) -> np.ndarray:
    """(7,) float64 from an OMPL RealVectorStateSpace state (the seven reads unrolled: each costs a
    boost.python call, and this runs twice per AIT* edge)."""
    g = state.__getitem__
    return np.array((g(0), g(1), g(2), g(3), g(4), g(5), g(6)), dtype=np.float64)


def segment_configs(a: np.ndarray, b: np.ndarray, resolution_rad: float) -> np.ndarray:
    """Configurations (n, 7) along a→b with ≤ resolution per joint, excluding a, including b."""
    n = max(1, int(np.ceil(np.abs(b - a).max() / resolution_rad)))
    t = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
    return a + t * (b - a)


def make_motion_validator(si, is_valid: ValidityFn, resolution_rad: float, certify=None,
                          edge_check: EdgeCheckFn | None = None):
    """A BatchMotionValidator instance (class built lazily so that importing this module needs no OMPL).

    With `certify` (a polyline test, (N, 7) -> bool: robot.collision.certify.SphereCertifier) an edge
    whose sampled configurations are valid must also be certified free over its whole motion, by the
    rule verification uses (in its sphere form, with the planning margin). With `edge_check` the
    sampled configurations are judged by it (stopping at an invalid one) instead of `is_valid`; it
    must agree with `is_valid` row by row.
    """
    ob, _, _ = _ompl()

    class BatchMotionValidator(ob.MotionValidator):
        """Checks a whole straight edge with one batched validity call."""

        def __init__(self, space_information):
            super().__init__(space_information)
            self.edges_checked = 0
            self.configs_checked = 0

        def checkMotion(self, s1, s2, *last_valid):  # noqa: N802 (OMPL's name)
            a, b = state_to_array(s1), state_to_array(s2)
            q = segment_configs(a, b, resolution_rad)
            self.edges_checked += 1
            self.configs_checked += q.shape[0]
            if edge_check is not None:  # index of an invalid configuration, or -1
                bad = edge_check(q, bool(last_valid))
            else:
                ok = np.asarray(is_valid(q), dtype=bool)
                bad = -1 if ok.all() else int(np.argmin(ok))
            # certify the polyline through the sampled configurations: short pieces, so one batched
            # distance call usually decides, and bisection runs only near obstacles
            if bad < 0 and (certify is None or certify(np.vstack([a[None], q]))):
                return True
            if last_valid:  # (State*, double) pair: fraction of the last valid configuration
                # (0 when all are valid but the edge is not certified: no prefix is known free)
                _set_last_valid(last_valid, max(bad, 0) / q.shape[0])
            return False

    return BatchMotionValidator(si)


def _set_last_valid(last_valid: tuple, fraction: float) -> None:
    """Report the fraction of an edge known valid into OMPL's (State*, double) pair, if bound."""
    try:
        last_valid[0].second = fraction
    except (AttributeError, TypeError):  # pragma: no cover - binding without the pair
        pass


def termination_rule(termination: str, *, budget_s, min_time_s, patience_s, epsilon, give_up_s, max_iterations,
                     min_iterations, patience_iterations, give_up_iterations) -> TerminationRule:
    """The AIT* stopping rule of :meth:`JointPlanner.plan`'s arguments (validated)."""
    if termination not in TERMINATION_MODES:
        raise ValueError(f"termination must be one of {', '.join(TERMINATION_MODES)}, got {termination!r}")
    if termination == "iterations":
        if max_iterations is None or max_iterations < 1:
            raise ValueError(f"termination='iterations' needs max_iterations >= 1, got {max_iterations!r}")
        return TerminationRule("iterations", maximum=int(max_iterations), minimum=min_iterations,
                               patience=patience_iterations, epsilon=epsilon, give_up=give_up_iterations)
    if budget_s is None:
        raise ValueError("termination='time' needs budget_s")
    return TerminationRule("time", maximum=budget_s, minimum=min_time_s, patience=patience_s, epsilon=epsilon,
                           give_up=give_up_s)


def _solve(planner, pdef, term: Termination) -> Termination:
    """Run the planner until `term` (checked between AIT* iterations) says stop; returns `term`."""
    ob, _, _ = _ompl()

    def done() -> bool:
        has = pdef.hasExactSolution()
        return term.check(has, planner.bestCost().value() if has else math.inf)

    planner.solve(ob.PlannerTerminationCondition(ob.PlannerTerminationConditionFn(done)))
    return term


@dataclass(frozen=True)
class PlanResult:
    """Result of :meth:`JointPlanner.plan`.

    Attributes:
        path: (N, 7) [rad] from start to a goal, or None without an exact solution.
        time_s: wall time of the planner's solve [s].
        cost: path length of the solution (OMPL cost), inf without one.
        first_solution_s: time to the first exact solution [s] (inf without one).
        improvements: number of times the best cost improved.
        hit_deadline: the hard wall-clock cap ended the search (time mode: the deadline, not the
            budget; iterations mode: the deadline or `budget_s`, and then `path` is None).
        iterations: termination checks made by the planner (its deterministic work count).
    """

    path: np.ndarray | None
    time_s: float
    cost: float
    first_solution_s: float
    improvements: int
    hit_deadline: bool
    iterations: int = 0


class JointPlanner:
    """AIT* in joint space for one scene (one validity function).

    Args:
        is_valid: batched validity ((B, 7) [rad] -> bool (B,) True where free).
        resolution_rad: edge discretisation [rad per joint].
        bound_margin_rad: the sampling box is REAL_JOINT_LIMITS tightened by this on both sides
            (widened where the start or a goal lies closer to a limit).
        batch_size: AIT* samples per batch.
        rewire_factor: AIT*'s rewire factor.
        edge_certifier: a robot.collision.certify.SphereCertifier: edges must also be certified
            (its margin capped near the start and goals of each plan); None: sampled edges only.
        edge_check: the edges' configurations, and the single sampled states, judged by this
            (:data:`EdgeCheckFn`, stopping at an invalid one; must agree with `is_valid` row by row)
            instead of `is_valid`; None: `is_valid`.
    """

    def __init__(
        self,
        is_valid: ValidityFn,
        *,
        resolution_rad: float = float(np.radians(3.0)),
        bound_margin_rad: float = 1e-3,
        batch_size: int = 100,
        rewire_factor: float = 1.1,
        edge_certifier=None,
        edge_check: EdgeCheckFn | None = None,
    ) -> None:
        self.is_valid = is_valid
        self.edge_check = edge_check
        self.edge_certifier = edge_certifier
        self.resolution_rad = float(resolution_rad)
        self.bound_margin_rad = float(bound_margin_rad)
        self.batch_size = int(batch_size)
        self.rewire_factor = float(rewire_factor)

    # -- setup -----------------------------------------------------------------------------------
    def _space_information(self, endpoints: np.ndarray, ends: np.ndarray | None = None):
        """SpaceInformation with bounds covering `endpoints`; the edge certifier's margin is capped
        by the clearance of `ends` (default: the endpoints: the start and the goals)."""
        ob, _, _ = _ompl()
        lo = np.minimum(REAL_JOINT_LIMITS[:, 0] + self.bound_margin_rad, endpoints.min(axis=0))
        hi = np.maximum(REAL_JOINT_LIMITS[:, 1] - self.bound_margin_rad, endpoints.max(axis=0))
        space = real_vector_space(DOF, lo, hi)  # made in C++: AIT*'s distance calls never reach Python
        si = ob.SpaceInformation(space)
        is_valid, edge_check = self.is_valid, self.edge_check

        def valid_state(state) -> bool:
            q = state_to_array(state)[None]
            # the edge check agrees with is_valid row by row, with one layer less per call
            return edge_check(q, True) < 0 if edge_check is not None else bool(is_valid(q)[0])

        checker = ob.StateValidityCheckerFn(valid_state)
        si.setStateValidityChecker(checker)
        certify = None if self.edge_certifier is None else self.edge_certifier.with_ends(
            endpoints if ends is None else ends)
        validator = make_motion_validator(si, is_valid, self.resolution_rad, certify, self.edge_check)
        si.setMotionValidator(validator)
        si.setup()
        # keep the Python objects alive as long as the SpaceInformation
        return si, space, (checker, validator, valid_state)

    @staticmethod
    def _state(space, q: np.ndarray):
        ob, _, _ = _ompl()
        s = ob.State(space)
        for i in range(DOF):
            s[i] = float(q[i])
        return s

    # -- planning --------------------------------------------------------------------------------
    def plan(self, start: np.ndarray, goals: np.ndarray, *, seed: int, budget_s: float | None = None,
             min_time_s: float = 0.0, patience_s: float = 0.1, epsilon: float = 0.01, deadline: float | None = None,
             give_up_s: float | None = None, termination: str = "time", max_iterations: int | None = None,
             min_iterations: int = 0, patience_iterations: int = 1000,
             give_up_iterations: int | None = None) -> PlanResult:
        """Plan from `start` (7,) to any of `goals` (K, 7) [rad]; see the module docstring.

        Args:
            seed: OMPL seed (≥ 1).
            budget_s: time mode: planner budget [s] (required); iterations mode: an optional extra
                wall-clock safety cap [s] (None: the deadline alone).
            min_time_s: time mode: keep improving at least this long after the start [s].
            patience_s, epsilon: cost convergence (relative improvement < epsilon for patience_s;
                epsilon is used by both modes).
            deadline: absolute ``time.perf_counter()`` value the search never passes.
            give_up_s: time mode: stop after this long [s] when no exact solution exists yet (None: at
                the budget); once one exists the search runs on to convergence or the budget.
            termination: ``"iterations"`` (deterministic) or ``"time"``.
            max_iterations: iterations mode: budget in termination checks (required).
            min_iterations: iterations mode: keep improving at least this many checks.
            patience_iterations: iterations mode: convergence patience in checks.
            give_up_iterations: iterations mode: stop after this many checks without an exact
                solution (None: at `max_iterations`).
        """
        rule = termination_rule(termination, budget_s=budget_s, min_time_s=min_time_s, patience_s=patience_s,
                                epsilon=epsilon, give_up_s=give_up_s, max_iterations=max_iterations,
                                min_iterations=min_iterations, patience_iterations=patience_iterations,
                                give_up_iterations=give_up_iterations)
        by_iterations = termination == "iterations"
        _, _, ou = _ompl()
        start = np.asarray(start, dtype=np.float64)
        goals = np.atleast_2d(np.asarray(goals, dtype=np.float64))
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_NONE)  # setSeed logs an error once sampling has started
        try:
            ou.RNG.setSeed(int(seed))
            si, space, keep = self._space_information(np.vstack([start[None], goals]))
            pdef, planner, goal_states = self._setup(si, space, start, goals)
            t0 = time.perf_counter()
            # iterations mode: budget_s is an extra wall-clock safety cap (its firing is a timeout)
            caps = [c for c in (deadline, t0 + budget_s if by_iterations and budget_s is not None else None)
                    if c is not None]
            term = _solve(planner, pdef, Termination(rule, deadline=min(caps) if caps else None))
            elapsed = time.perf_counter() - t0
            if not pdef.hasExactSolution() or (by_iterations and term.capped):
                return PlanResult(None, elapsed, np.inf, np.inf, 0, term.capped, term.checks)
            path, length = self._solution(pdef, start, goals)
            del keep, goal_states
            return PlanResult(path, elapsed, length, term.first_s, term.improvements, term.capped, term.checks)
        finally:
            ou.setLogLevel(level)

    def _setup(self, si, space, start: np.ndarray, goals: np.ndarray):
        """(ProblemDefinition, AITstar set up for it, goal states to keep alive) for start (7,) → goals (K, 7)."""
        ob, og, _ = _ompl()
        pdef = ob.ProblemDefinition(si)
        pdef.addStartState(self._state(space, start))
        goal = ob.GoalStates(si)
        goal_states = [self._state(space, g) for g in goals]
        for g in goal_states:
            goal.addState(g)
        pdef.setGoal(goal)
        # no objective set: AIT*'s setup makes its default, the same PathLengthOptimizationObjective,
        # in C++. One made here is a boost.python wrapper whose every virtual call (AIT* makes
        # millions: motionCost, combineCosts, isCostBetterThan, ...) looks its name up on the Python
        # object: that was ~60 % of the planner's time, for the same paths bit for bit.
        planner = og.AITstar(si)
        planner.setBatchSize(self.batch_size)
        planner.setRewireFactor(self.rewire_factor)
        planner.setMaxNumberOfGoals(max(1, len(goals)))
        planner.setProblemDefinition(pdef)
        planner.setup()
        return pdef, planner, goal_states

    @staticmethod
    def _solution(pdef, start: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, float]:
        """The exact solution as (N, 7) [rad], its ends snapped onto the start and the goal it reached,
        and its OMPL length."""
        sol = pdef.getSolutionPath()
        path = np.array([state_to_array(sol.getState(i)) for i in range(sol.getStateCount())])
        path[0] = start
        k = int(np.argmin(np.abs(goals - path[-1]).max(axis=1)))
        path[-1] = goals[k]
        return path, float(sol.length())

    def shortcut(self, path: np.ndarray, *, seed: int, rounds: int = 1, max_steps: int = 0,
                 interpolate_to: int = 0) -> np.ndarray:
        """Rope shortcutting then partial shortcutting of a path (N, 7) with the batched validator.

        Each round first interpolates the path to at least `interpolate_to` states (0: never), which
        gives the shortcuts more places to start and end (measured on cubby plans: 5-25 % shorter EE
        paths for ~15 ms). The endpoints are kept exactly. Uses OMPL's RNG (seeded by `seed`).
        """
        ob, og, ou = _ompl()
        path = np.asarray(path, dtype=np.float64)
        if path.shape[0] < 3:
            return path.copy()
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        try:
            ou.RNG.setSeed(int(seed))
            si, space, keep = self._space_information(path, ends=path[[0, -1]])
            geo = og.PathGeometric(si)
            states = [self._state(space, q) for q in path]
            for s in states:
                geo.append(s())
            simplifier = og.PathSimplifier(si)
            for _ in range(rounds):
                if interpolate_to > geo.getStateCount():
                    geo.interpolate(int(interpolate_to))
                simplifier.ropeShortcutPath(geo)
                simplifier.partialShortcutPath(geo, max_steps)
                simplifier.ropeShortcutPath(geo)
            out = np.array([state_to_array(geo.getState(i)) for i in range(geo.getStateCount())])
            out[0], out[-1] = path[0], path[-1]
            del keep
            return out
        finally:
            ou.setLogLevel(level)
