"""OMPL AIT* for the floating gripper in SE(3), with batched edge checks.

The state space is `ompl.base.SE3StateSpace` with xyz bounds from :class:`SE3PlannerConfig`; the
path-length objective is OMPL's SE(3) distance (translation [m] + `rotation_weight` × rotation
angle [rad]). A state's
validity and an edge's validity are both decided by a batched `collision_fn(poses (B, 4, 4)) -> bool
(B,)` (the gripper alone): :class:`BatchedSE3MotionValidator` interpolates the whole edge (linear
translation, quaternion slerp: OMPL's own SE(3) interpolation) and checks every pose in one call.

Determinism: OMPL's random numbers come from its process-global seed generator, which the Hybrid
expert re-seeds (``ompl.util.RNG.setSeed``) from the problem's rng before each plan; every RNG the
planner and the simplifier create then draws the same seeds (re-seeding works after sampling has
started, despite the error OMPL logs).

Termination (`SE3PlannerConfig.termination`):
 - ``"iterations"`` (deterministic): counted in termination checks, the calls AIT* makes to its
   termination condition (one per sampled state and one per search iteration): `max_iterations`,
   or once an exact solution exists and `min_iterations` passed, when the best cost has not
   improved by a relative `convergence_epsilon` for `convergence_patience_iterations` checks. The
   wall clock (`deadline`) is a safety cap only: when it fires no path is returned
   (:attr:`SE3PlanResult.hit_deadline`), so the caller records ``timeout``.
 - ``"time"``: the budget [s], or once an exact solution exists and `min_time_s` has passed, when
   the best cost has not improved by a relative `convergence_epsilon` for `convergence_patience_s`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from experts.hybrid.config import SE3PlannerConfig
from experts.termination import Termination
from robot.transforms import make_pose, matrix_to_quat, quat_to_matrix

CollisionFn = Callable[[np.ndarray], np.ndarray]
#: one pose's collision from position and quaternion: (x, y, z, qw, qx, qy, qz) -> bool
StateCollisionFn = Callable[[float, float, float, float, float, float, float], bool]


def slerp_poses(p0: np.ndarray, q0: np.ndarray, p1: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Poses (T, 4, 4) between (p0, q0) and (p1, q1) (xyz, wxyz) at fractions t (T,): lerp + slerp."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1 = -q1
        dot = -dot
    t = np.asarray(t, dtype=np.float64)
    if dot > 0.9995:
        q = q0[None] + t[:, None] * (q1 - q0)[None]
    else:
        theta = np.arccos(min(dot, 1.0))
        s = np.sin(theta)
        q = (np.sin((1 - t) * theta) / s)[:, None] * q0[None] + (np.sin(t * theta) / s)[:, None] * q1[None]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = np.asarray(p0)[None] + t[:, None] * (np.asarray(p1) - np.asarray(p0))[None]
    return make_pose(quat_to_matrix(q), p)


def _state_xyzq(s) -> tuple[np.ndarray, np.ndarray]:
    r = s.rotation()
    return np.array([s.getX(), s.getY(), s.getZ()]), np.array([r.w, r.x, r.y, r.z])


def _set_state(s, pose: np.ndarray) -> None:
    s.setXYZ(float(pose[0, 3]), float(pose[1, 3]), float(pose[2, 3]))
    w, x, y, z = matrix_to_quat(pose[:3, :3])
    r = s.rotation()
    r.w, r.x, r.y, r.z = float(w), float(x), float(y), float(z)


def _make_motion_validator(ob, si, collision_fn: CollisionFn, config: SE3PlannerConfig):
    from experts.hybrid.gripper import gripper_spheres
    from robot.collision.certify import gripper_reach

    # every point of a gripper sphere centre moves at most |Δt| + θ · reach along a lerp + slerp edge
    reach = gripper_reach(gripper_spheres()[0])

    class BatchedSE3MotionValidator(ob.MotionValidator):
        """Checks a whole SE(3) edge with one batched collision call, at poses spaced so that no
        gripper sphere centre moves more than `edge_resolution_m` between two of them (the spacing
        form of robot.collision.certify's bound), and no more than `edge_resolution_rad` of rotation."""

        def __init__(self):
            super().__init__(si)

        def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL's name
            p0, q0 = _state_xyzq(s1)
            p1, q1 = _state_xyzq(s2)
            dist = float(np.linalg.norm(p1 - p0))
            ang = 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(q0, q1))))))
            n = int(max(np.ceil((dist + ang * reach) / config.edge_resolution_m), np.ceil(ang / config.edge_resolution_rad), 1)) + 1
            poses = slerp_poses(p0, q0, p1, q1, np.linspace(0.0, 1.0, n))
            return not bool(np.any(collision_fn(poses)))

    return BatchedSE3MotionValidator()


@dataclass(frozen=True)
class SE3PlanResult:
    """Result of :func:`plan_se3_result`.

    Attributes:
        poses: (N, 4, 4) `T_gripper_in_base` from start to goal, or None.
        iterations: termination checks the planner made (0 when it did not run).
        hit_deadline: the wall-clock safety cap (`deadline`) ended the search.
        time_s: wall time of the search [s].
    """

    poses: np.ndarray | None
    iterations: int = 0
    hit_deadline: bool = False
    time_s: float = 0.0


def plan_se3(
    start_pose: np.ndarray,
    goal_pose: np.ndarray,
    collision_fn: CollisionFn,
    config: SE3PlannerConfig | None = None,
    budget_s: float | None = None,
    *,
    max_iterations: int | None = None,
    deadline: float | None = None,
    state_collision_fn: StateCollisionFn | None = None,
) -> np.ndarray | None:
    """Plan a collision-free path of the floating gripper from start_pose to goal_pose.

    Args:
        start_pose, goal_pose: `T_gripper_in_base` (4, 4).
        collision_fn: batched gripper collision, poses (B, 4, 4) -> bool (B,).
        config: planner settings (default SE3PlannerConfig()).
        budget_s: time mode: overrides `config.budget_s` (e.g. what is left of a hard timeout);
            ignored in iterations mode.
        max_iterations: iterations mode: overrides `config.max_iterations`.
        deadline: absolute ``time.perf_counter()`` value the search never passes (iterations mode:
            the safety cap; when it fires the result is None).
        state_collision_fn: the single sampled states' check from the state's seven numbers
            (e.g. experts.hybrid.gripper.GripperChecker.state_collision); it must agree with
            `collision_fn` bit for bit. None: `collision_fn` on the one pose.

    Returns:
        `config.waypoints` poses (N, 4, 4) from start to goal, evenly spaced in OMPL's SE(3)
        distance, or None when no exact solution was found (or start/goal are in collision).
    """
    return plan_se3_result(start_pose, goal_pose, collision_fn, config, budget_s, max_iterations=max_iterations,
                           deadline=deadline, state_collision_fn=state_collision_fn).poses


def plan_se3_result(
    start_pose: np.ndarray,
    goal_pose: np.ndarray,
    collision_fn: CollisionFn,
    config: SE3PlannerConfig | None = None,
    budget_s: float | None = None,
    *,
    max_iterations: int | None = None,
    deadline: float | None = None,
    state_collision_fn: StateCollisionFn | None = None,
) -> SE3PlanResult:
    """:func:`plan_se3` with the planner's iteration count and whether the safety cap fired."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    config = config if config is not None else SE3PlannerConfig()
    by_iterations = config.termination == "iterations"
    budget = config.budget_s if budget_s is None else float(budget_s)
    max_n = int(config.max_iterations if max_iterations is None else max_iterations)
    if (by_iterations and max_n <= 0) or (not by_iterations and budget <= 0):
        return SE3PlanResult(None)
    if deadline is not None and time.perf_counter() >= deadline:
        return SE3PlanResult(None, hit_deadline=True)
    start_pose = np.asarray(start_pose, dtype=np.float64)
    goal_pose = np.asarray(goal_pose, dtype=np.float64)
    if np.any(collision_fn(np.stack([start_pose, goal_pose]))):
        return SE3PlanResult(None)
    ou.setLogLevel(ou.LOG_ERROR)  # AIT*'s setup warns that it defaults to path length (as meant)
    si, space, keep = _se3_space_information(ob, collision_fn, config, state_collision_fn)
    start = ob.State(space)
    goal = ob.State(space)
    _set_state(start(), start_pose)
    _set_state(goal(), goal_pose)
    if not space.satisfiesBounds(start()) or not space.satisfiesBounds(goal()):
        return SE3PlanResult(None)
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(start, goal)
    # no objective set: AIT*'s setup makes its default PathLengthOptimizationObjective in C++ (one
    # made here is a boost.python wrapper whose every virtual call AIT* makes looks its name up on
    # the Python object; the same paths, see experts/global_expert/ompl_joint.py)
    planner = og.AITstar(si)
    planner.setBatchSize(int(config.batch_size))
    planner.setProblemDefinition(pdef)
    planner.setup()

    rule = config.termination_rule()
    rule = dataclasses.replace(rule, maximum=max_n if by_iterations else budget)
    term = Termination(rule, deadline=deadline)

    def done() -> bool:
        has = pdef.hasExactSolution()
        return term.check(has, planner.bestCost().value() if has else math.inf)

    planner.solve(ob.PlannerTerminationCondition(ob.PlannerTerminationConditionFn(done)))
    elapsed = term.elapsed()
    n, capped = term.checks, term.capped
    if not pdef.hasExactSolution() or (by_iterations and capped):
        return SE3PlanResult(None, n, capped, elapsed)
    poses = _solution_poses(og, si, pdef.getSolutionPath(), config, start_pose, goal_pose)
    del keep
    return SE3PlanResult(poses, n, capped, elapsed)


def _se3_space_information(ob, collision_fn: CollisionFn, config: SE3PlannerConfig,
                           state_collision_fn: StateCollisionFn | None = None):
    """(SpaceInformation, SE3StateSpace, objects to keep alive) with the config's bounds, rotation
    weight, the validity checker (`state_collision_fn` on the state's numbers when given) and the
    batched motion validator."""
    space = ob.SE3StateSpace()
    bounds = ob.RealVectorBounds(3)
    for i in range(3):
        bounds.setLow(i, float(config.xyz_low[i]))
        bounds.setHigh(i, float(config.xyz_high[i]))
    space.setBounds(bounds)
    if config.rotation_weight != 1.0:
        space.setSubspaceWeight(1, float(config.rotation_weight))  # SO(3) part of the distance (path cost)
    si = ob.SpaceInformation(space)

    if state_collision_fn is not None:
        def valid(s) -> bool:
            r = s.rotation()
            return not state_collision_fn(s.getX(), s.getY(), s.getZ(), r.w, r.x, r.y, r.z)
    else:
        def valid(s) -> bool:
            p, q = _state_xyzq(s)
            return not bool(collision_fn(make_pose(quat_to_matrix(q), p)[None])[0])

    si.setStateValidityChecker(ob.StateValidityCheckerFn(valid))
    validator = _make_motion_validator(ob, si, collision_fn, config)
    si.setMotionValidator(validator)
    si.setup()
    return si, space, (valid, validator)


def _solution_poses(og, si, path, config: SE3PlannerConfig, start_pose: np.ndarray, goal_pose: np.ndarray) -> np.ndarray:
    """The solution path (rope-shortcut when `config.simplify`, interpolated to `config.waypoints`)
    as poses (N, 4, 4), its ends set exactly to the start and goal poses."""
    if config.simplify:
        simplifier = og.PathSimplifier(si)
        simplifier.ropeShortcutPath(path)
    path.interpolate(int(config.waypoints))
    n = path.getStateCount()
    xyz, quat = np.empty((n, 3)), np.empty((n, 4))
    for i in range(n):
        xyz[i], quat[i] = _state_xyzq(path.getState(i))
    poses = make_pose(quat_to_matrix(quat), xyz)
    poses[0] = start_pose
    poses[-1] = goal_pose
    return poses
