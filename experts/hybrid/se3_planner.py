"""OMPL AIT* for the floating gripper in SE(3), with batched edge checks.

The state space is `ompl.base.SE3StateSpace` with xyz bounds from :class:`SE3PlannerConfig`; the
path-length objective is OMPL's SE(3) distance (translation [m] + rotation angle [rad]). A state's
validity and an edge's validity are both decided by a batched `collision_fn(poses (B, 4, 4)) -> bool
(B,)` (the gripper alone): :class:`BatchedSE3MotionValidator` interpolates the whole edge (linear
translation, quaternion slerp: OMPL's own SE(3) interpolation) and checks every pose in one call.

OMPL's random numbers come from its process-global RNG (its seed can be set once per process, before
any sampling), so a plan is not reproducible from a per-problem seed; the fabric that follows is
deterministic.

Termination: the budget, or once an exact solution exists and `min_time_s` has passed, when the best
cost has not improved by a relative `convergence_epsilon` for `convergence_patience_s`.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from experts.hybrid.config import SE3PlannerConfig
from robot.transforms import make_pose, matrix_to_quat, quat_to_matrix

CollisionFn = Callable[[np.ndarray], np.ndarray]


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
    class BatchedSE3MotionValidator(ob.MotionValidator):
        """Checks a whole SE(3) edge with one batched collision call."""

        def __init__(self):
            super().__init__(si)

        def checkMotion(self, s1, s2, *rest):  # noqa: N802 - OMPL's name
            p0, q0 = _state_xyzq(s1)
            p1, q1 = _state_xyzq(s2)
            dist = float(np.linalg.norm(p1 - p0))
            ang = 2.0 * float(np.arccos(min(1.0, abs(float(np.dot(q0, q1))))))
            n = int(max(np.ceil(dist / config.edge_resolution_m), np.ceil(ang / config.edge_resolution_rad), 1)) + 1
            poses = slerp_poses(p0, q0, p1, q1, np.linspace(0.0, 1.0, n))
            return not bool(np.any(collision_fn(poses)))

    return BatchedSE3MotionValidator()


def plan_se3(
    start_pose: np.ndarray,
    goal_pose: np.ndarray,
    collision_fn: CollisionFn,
    config: SE3PlannerConfig | None = None,
    budget_s: float | None = None,
) -> np.ndarray | None:
    """Plan a collision-free path of the floating gripper from start_pose to goal_pose.

    Args:
        start_pose, goal_pose: `T_gripper_in_base` (4, 4).
        collision_fn: batched gripper collision, poses (B, 4, 4) -> bool (B,).
        config: planner settings (default SE3PlannerConfig()).
        budget_s: overrides `config.budget_s` (e.g. what is left of a hard timeout).

    Returns:
        `config.waypoints` poses (N, 4, 4) from start to goal, evenly spaced in OMPL's SE(3)
        distance, or None when no exact solution was found (or start/goal are in collision).
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    config = config if config is not None else SE3PlannerConfig()
    budget = config.budget_s if budget_s is None else float(budget_s)
    if budget <= 0:
        return None
    start_pose = np.asarray(start_pose, dtype=np.float64)
    goal_pose = np.asarray(goal_pose, dtype=np.float64)
    if np.any(collision_fn(np.stack([start_pose, goal_pose]))):
        return None
    ou.setLogLevel(ou.LOG_WARN)

    space = ob.SE3StateSpace()
    bounds = ob.RealVectorBounds(3)
    for i in range(3):
        bounds.setLow(i, float(config.xyz_low[i]))
        bounds.setHigh(i, float(config.xyz_high[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def valid(s) -> bool:
        p, q = _state_xyzq(s)
        return not bool(collision_fn(make_pose(quat_to_matrix(q), p)[None])[0])

    si.setStateValidityChecker(ob.StateValidityCheckerFn(valid))
    validator = _make_motion_validator(ob, si, collision_fn, config)
    si.setMotionValidator(validator)
    si.setup()

    start = ob.State(space)
    goal = ob.State(space)
    _set_state(start(), start_pose)
    _set_state(goal(), goal_pose)
    if not space.satisfiesBounds(start()) or not space.satisfiesBounds(goal()):
        return None
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(start, goal)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.AITstar(si)
    planner.setBatchSize(int(config.batch_size))
    planner.setProblemDefinition(pdef)
    planner.setup()

    t0 = time.perf_counter()
    track = {"best": np.inf, "since": None, "first": None}

    def done() -> bool:
        now = time.perf_counter()
        if now - t0 >= budget:
            return True
        if not pdef.hasExactSolution():
            return False
        cost = pdef.getSolutionPath().length()
        if track["first"] is None:
            track["first"] = now
        if cost < track["best"] * (1.0 - config.convergence_epsilon):
            track["best"] = cost
            track["since"] = now
        return now - track["first"] >= config.min_time_s and now - track["since"] >= config.convergence_patience_s

    planner.solve(ob.PlannerTerminationCondition(ob.PlannerTerminationConditionFn(done)))
    if not pdef.hasExactSolution():
        return None
    path = pdef.getSolutionPath()
    if config.simplify:
        simplifier = og.PathSimplifier(si)
        simplifier.ropeShortcutPath(path)
    path.interpolate(int(config.waypoints))
    poses = np.empty((path.getStateCount(), 4, 4))
    for i in range(path.getStateCount()):
        p, q = _state_xyzq(path.getState(i))
        poses[i] = make_pose(quat_to_matrix(q), p)
    poses[0] = start_pose
    poses[-1] = goal_pose
    return poses
