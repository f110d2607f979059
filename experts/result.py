"""The outcome of one expert solve, and the error codes every stage records.

An :class:`ExpertOutcome` is a small immutable value: the accepted trajectory (50, 7) [rad] or None,
the error codes that rejected it (empty when accepted), the planner time and the total time [s],
and the metrics of :func:`experts.metrics.trajectory_metrics` (the index's metric columns).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

ENV_COLLISION = "env_collision"
SELF_COLLISION = "self_collision"
JOINT_LIMIT = "joint_limit"
MISS_POSITION = "miss_position"
MISS_ORIENTATION = "miss_orientation"
WRONG_VOLUME = "wrong_volume"
HIGH_JERK = "high_jerk"
TIMEOUT = "timeout"
NO_IK = "no_ik"
NO_PLAN = "no_plan"
START_INVALID = "start_invalid"
GOAL_INVALID = "goal_invalid"
#: free of the obstacles, but the certified mesh clearance of the motion is below the margin
LOW_CLEARANCE = "low_clearance"
#: the trajectory does not begin at the problem's start configuration (verification)
START_MISMATCH = "start_mismatch"

#: Every error code, in the order the docs list them.
ERROR_CODES: tuple[str, ...] = (
    ENV_COLLISION,
    SELF_COLLISION,
    JOINT_LIMIT,
    MISS_POSITION,
    MISS_ORIENTATION,
    WRONG_VOLUME,
    HIGH_JERK,
    TIMEOUT,
    NO_IK,
    NO_PLAN,
    START_INVALID,
    GOAL_INVALID,
    LOW_CLEARANCE,
    START_MISMATCH,
)

#: Number of waypoints of every stored trajectory.
TRAJECTORY_STEPS = 50

DIRECTIONS: tuple[str, ...] = ("forward", "backward")


@dataclass(frozen=True)
class ExpertOutcome:
    """One expert result for one planning direction.

    Attributes:
        direction: "forward" or "backward".
        accepted: True when the trajectory passed verification (then ``error_codes == ()``).
        error_codes: codes from :data:`ERROR_CODES`, sorted in that order, no duplicates.
        trajectory: (50, 7) float64 joint positions [rad] evenly spaced in time, or None when no
            trajectory was produced (no_ik, no_plan, timeout, start_invalid, goal_invalid).
            A rejected outcome may still carry the trajectory that failed verification.
        plan_time_s: wall time of the planner itself [s].
        total_time_s: wall time of the whole solve (IK, plan, smoothing, verification) [s].
        metrics: the index's metric columns (see :data:`experts.metrics.METRIC_KEYS`); NaN when there
            is no trajectory.
        target_pose: (7,) float64 pose7 (xyz [m] + quaternion w, x, y, z) of the `right_gripper`
            target the trajectory was judged against, i.e. the one it reached: with symmetric
            grasps the nearer of T, T·Rz(π) (experts.grasp); None when there is no trajectory or
            the expert did not say (datagen then stores the requested target).
    """

    direction: str
    accepted: bool
    error_codes: tuple[str, ...]
    trajectory: np.ndarray | None
    plan_time_s: float
    total_time_s: float
    metrics: dict[str, float] = field(default_factory=dict)
    target_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, got {self.direction!r}")
        unknown = [c for c in self.error_codes if c not in ERROR_CODES]
        if unknown:
            raise ValueError(f"unknown error codes {unknown}; valid codes: {', '.join(ERROR_CODES)}")
        if self.accepted and self.error_codes:
            raise ValueError(f"an accepted outcome has no error codes, got {self.error_codes}")
        if self.accepted and self.trajectory is None:
            raise ValueError("an accepted outcome carries its trajectory")
        if self.trajectory is not None:
            traj = np.asarray(self.trajectory, dtype=np.float64)
            if traj.shape != (TRAJECTORY_STEPS, 7):
                raise ValueError(f"trajectory must have shape (50, 7), got {traj.shape}")
            traj.flags.writeable = False
            object.__setattr__(self, "trajectory", traj)
        object.__setattr__(self, "error_codes", sort_codes(self.error_codes))
        if self.target_pose is not None:
            tp = np.array(self.target_pose, dtype=np.float64)
            if tp.shape != (7,) or not np.all(np.isfinite(tp)):
                raise ValueError(f"target_pose must be 7 finite numbers (xyz + wxyz), got shape {tp.shape}")
            tp.flags.writeable = False
            object.__setattr__(self, "target_pose", tp)

    @classmethod
    def failure(
        cls,
        direction: str,
        codes: tuple[str, ...] | list[str] | str,
        *,
        plan_time_s: float = 0.0,
        total_time_s: float = 0.0,
        trajectory: np.ndarray | None = None,
        metrics: dict[str, float] | None = None,
        target_pose: np.ndarray | None = None,
    ) -> "ExpertOutcome":
        """A rejected outcome with `codes` (one code or several)."""
        from experts.metrics import empty_metrics

        codes = (codes,) if isinstance(codes, str) else tuple(codes)
        return cls(
            direction=direction,
            accepted=False,
            error_codes=codes,
            trajectory=trajectory,
            plan_time_s=float(plan_time_s),
            total_time_s=float(total_time_s),
            metrics=dict(metrics) if metrics is not None else empty_metrics(),
            target_pose=target_pose,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the trajectory as nested lists or None)."""
        return {
            "direction": self.direction,
            "accepted": self.accepted,
            "error_codes": list(self.error_codes),
            "trajectory": None if self.trajectory is None else self.trajectory.tolist(),
            "plan_time_s": self.plan_time_s,
            "total_time_s": self.total_time_s,
            "metrics": {k: _jsonable(v) for k, v in self.metrics.items()},
            "target_pose": None if self.target_pose is None else self.target_pose.tolist(),
        }


def sort_codes(codes) -> tuple[str, ...]:
    """Deduplicate error codes and order them as in :data:`ERROR_CODES`."""
    s = set(codes)
    return tuple(c for c in ERROR_CODES if c in s)


def _jsonable(v: float) -> float | None:
    v = float(v)
    return None if not np.isfinite(v) else v
