"""Configuration of the Global expert."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from experts.exceptions import ExpertConfigError
from experts.smoothing import SmoothingConfig
from experts.verify import VerifyConfig


@dataclass(frozen=True)
class GlobalExpertConfig:
    """IK → AIT* (joint space) → shortcutting → collision-aware spline → 50 steps → verification.

    Attributes:
        planner_budget_s: AIT* budget [s]; the search ends earlier on cost convergence.
        min_time_s: once an exact solution exists, keep improving at least until this time [s].
        convergence_patience_s: stop when the best cost has not improved by `convergence_epsilon`
            (relative) for this long [s].
        convergence_epsilon: relative cost improvement that counts as progress.
        time_limit_s: hard wall-clock limit of one solve (IK, plan, smoothing, verification) [s].
        collision_resolution_rad: joint step [rad] at which edges and splines are checked (3°).
        bound_margin_rad: the sampling box is REAL_JOINT_LIMITS tightened by this [rad].
        batch_size: AIT* samples per batch.
        rewire_factor: AIT* rewire factor.
        shortcut_rounds: rounds of rope + partial shortcutting (0: none).
        shortcut_interpolate: each round first interpolates the path to at least this many states
            (more places for shortcuts to start and end; 0: never). Measured with 30 on 12 pairs
            per type: EE path 119 -> 112 cm cubby, 47 -> 40 cm dresser, but 2 of 24 merged-cubby
            trajectories high_jerk and ~20 % more time, so off by default.
        smoothing_attempts: shortcut + smoothing attempts (fresh random shortcuts) while the result
            is invalid or its max jerk exceeds the verification threshold; the best one is kept.
        ik_goals: goal configurations to plan to when the goal is given as a pose.
        ik_retries: IK solutions checked (nearest to the start first) for the goals of a pose goal.
        ik_q7_samples: evenly spaced q7 values whose IK branches are the candidates for those goals
            (the posture rule: ranked by robot.ik.posture_distance to the start).
        spin_replan_deg: the spin rule: an accepted trajectory to a pose goal whose hand rotation
            travelled exceeds this [deg] is planned again to the IK solutions that turn the hand
            least along a straight joint segment (experts.global_expert.expert.GlobalExpert._despin);
            the replan is kept when it is accepted and turns the hand less (360: never).
        goal_rotation_slack_deg: the spin rule's goals: free IK solutions whose straight-segment
            hand rotation from the start (robot.winding.line_hand_rotation) is within this [deg]
            of the least among them.
        near_goals: for a goal given as a pose with a configuration (our scenes' candidates), this
            many extra IK solutions of the pose nearest to the start join the goal set (0: plan to
            the given configuration only). Configuration goals of `mpigen plan` files stay exact.
        retreat: when AIT* finds nothing within `retreat_after_s`, back the hand out along its
            approach axis from the start and each goal and plan between the retreat ends with the
            rest of the budget (experts.global_expert.retreat).
        retreat_after_s: the first, plain attempt gives up after this long without a solution [s]
            (with one it runs on to convergence or the budget).
        retreat_clearance_m: a retreat stops once the sphere clearance reaches this [m].
        retreat_first_clearance_m: when the start or a goal has less sphere clearance than this [m],
            the retreat fallback runs at once, without the plain first attempt (0: never).
        retreat_distance_m: longest retreat of the hand [m].
        termination: "iterations" (deterministic: AIT* and the retreat fallback counted in AIT*
            termination checks, the fields below; `time_limit_s` is only a safety cap whose firing
            records `timeout`) or "time" (`planner_budget_s`, `min_time_s`,
            `convergence_patience_s`, `retreat_after_s`; the path depends on the machine's load).
        max_iterations: iterations mode: AIT* budget in termination checks (first attempt and
            retreat attempt together). 6,000 (10,000 before round 9): on 1,000 Global directions
            of the fidelity bench's paper mix, 698 of the 700 successful plans of a direction
            needed at most 4,000 checks (first solution and convergence; p99 3,072), while the
            failing attempts, whose checks get slower as AIT*'s graph grows (2-7 s for 10,000
            against 0.2-0.5 s for 2,000), were most of the Global's time: a few of the hardest
            pairs took 10-30 s each. 6,000 with 4 `plan_attempts` (more seeds, each searching less)
            and `retry_budget_share` take the same 1,000 directions in half the CPU and accept 996
            of them instead of 994 (docs/benchmarks.md, round 9). Re-checked in round 10, when
            the slowing checks turned out to be mostly the Python-made joint space's override
            lookups (experts.ompl_spaces): 10,000 accepts the same directions on two paper-mix
            seeds for 1.3-1.5x the CPU, so 6,000 stays.
        min_iterations: iterations mode: once a solution exists, keep improving at least this long.
        convergence_patience_iterations: iterations mode: stop when the best cost has not improved
            by `convergence_epsilon` for this many checks.
        retreat_after_iterations: iterations mode: the first attempt gives up after this many
            checks without a solution (0: retreat first).
        plan_attempts: AIT* runs (fresh seeds) while none finds a path: the first may retreat first,
            the later ones run the plain attempt and then the retreat fallback. On the paper mix
            the retreat's search succeeds with some seeds and not with others: 6 of the 13
            no_plan directions of 1,000 were planned with another seed (3 attempts; 2 left one).
            4 since round 9, with the smaller `max_iterations`.
        retry_budget_share: the second chances, AIT* runs for a direction that already has an
            outcome (the certified retry's and the spin rule's plans), search with this share of
            the plan budget (`max_iterations`, or `planner_budget_s` in time mode) per attempt
            (1: the full budget). Measured on 1,000 Global directions of the fidelity bench (paper
            mix, `max_iterations` 10,000): their successful searches needed at most 1,276
            (certified retry) and 3,507 (spin rule) checks, while their failing ones ran all
            10,000, and those failures were 89 s of the 269 s the Global spent; 0.67 of 6,000 is
            about 4,000 checks.
        backward_after_no_plan: solve_pair: when the forward plan fails, the backward direction is
            still planned on its own (its goal set, IK solutions of the start pose nearest the
            pair's goal configuration, is another problem); off: both directions record the
            forward failure.
        bridge_backward: solve_pair: when the forward plan ends at another IK solution of the goal pose
            than the backward start, join the two by a straight joint-space segment when it is free
            and short (`bridge_max_joint_rad`, `bridge_max_rotation_deg`) and reuse the plan
            reversed (else the backward direction is planned on its own).
        reverse_sibling: solve_pair: when one direction is accepted and the other failed (not by
            timeout), the failed one is made from the accepted trajectory reversed in time (as it is
            when it begins at the failed direction's start, else joined to it by a short free bridge
            and smoothed again) and verified against its own problem
            (GlobalExpert._from_sibling). On the paper mix (1,000 directions, seed 424242) it
            recovers merged-cubby 189/0 forward (no_plan; its backward ends at the pair's start).
        bridge_max_joint_rad: longest bridge: max |Δq_j| over the joints [rad].
        bridge_max_rotation_deg: longest bridge: hand rotation travelled along it (FK at the
            planner's resolution) [deg]; a bridge between two IK solutions of one pose can spin the
            hand in place.
        symmetric_grasp: a target T and T·Rz(π) about the approach axis are the same grasp
            (experts.grasp): the goal set holds IK solutions of both, verification judges the
            final pose against the nearer, and the outcome's target_pose is the one reached.
        checker: planning collision checker: "spheres" (robot.collision.spheres.SphereChecker).
        smoothing: spline smoothing and retiming settings.
        verify: verification thresholds.
        certify_edges: AIT* and shortcut edges are certified over their whole motion by the sphere
            form of verification's rule (robot.collision.certify.SphereCertifier). Off by default:
            it costs 2-3x the CPU per accepted trajectory in cubbies and dressers (docs/benchmarks.md,
            bench/clearance.py), while verification's certificate alone keeps the stored data free.
        certify_smoothing: the smoothing's checks (spline grid and 50-step output) are certified
            the same way (off by default for the same reason; alone it raised high_jerk).
        certify_retry: a trajectory that verification rejects for env_collision or low_clearance
            is made again by the planner rule (docs/verification.md §2.3): shortcut and smoothing
            certified, and, when the raw plan itself is not certified, AIT* again with certified
            edges first (GlobalExpert._certified_retry). Costs nothing where verification accepts.
        planning_margin_m: sphere clearance [m] the certified edges and smoothing keep (the sphere
            model inflated by it); None: verify.clearance_margin_m.
            Each sphere's requirement is capped at half its clearance at the start and goals (as
            verification caps each link's), which may sit closer than the margin.
    """

    planner_budget_s: float = 2.0
    min_time_s: float = 0.0
    convergence_patience_s: float = 0.1
    convergence_epsilon: float = 0.01
    time_limit_s: float = 10.0
    collision_resolution_rad: float = float(np.radians(3.0))
    bound_margin_rad: float = 1e-3
    batch_size: int = 100
    rewire_factor: float = 1.1
    shortcut_rounds: int = 2
    shortcut_interpolate: int = 0
    smoothing_attempts: int = 3
    ik_goals: int = 4
    ik_retries: int = 200
    ik_q7_samples: int = 64
    near_goals: int = 2
    spin_replan_deg: float = 270.0
    goal_rotation_slack_deg: float = 45.0
    retreat: bool = True
    retreat_after_s: float = 0.4
    retreat_clearance_m: float = 0.03
    retreat_first_clearance_m: float = 0.005
    retreat_distance_m: float = 0.15
    termination: str = "iterations"
    max_iterations: int = 6000
    min_iterations: int = 0
    convergence_patience_iterations: int = 500
    retreat_after_iterations: int = 2000
    plan_attempts: int = 4
    retry_budget_share: float = 0.67
    backward_after_no_plan: bool = True
    bridge_backward: bool = True
    reverse_sibling: bool = True
    bridge_max_joint_rad: float = 0.5
    bridge_max_rotation_deg: float = 20.0
    symmetric_grasp: bool = True
    checker: str = "spheres"
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    certify_edges: bool = False
    certify_smoothing: bool = False
    certify_retry: bool = True
    planning_margin_m: float | None = None

    def __post_init__(self) -> None:
        if self.planning_margin_m is not None and not 0 <= self.planning_margin_m <= 0.1:
            raise ExpertConfigError(f"GlobalExpertConfig.planning_margin_m must be in [0, 0.1] or None, got {self.planning_margin_m!r}")

        for name in ("planner_budget_s", "convergence_patience_s", "time_limit_s", "collision_resolution_rad",
                     "retreat_clearance_m", "retreat_distance_m", "bridge_max_joint_rad", "bridge_max_rotation_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ExpertConfigError(f"GlobalExpertConfig.{name} must be positive, got {v!r}")
        for name in ("min_time_s", "convergence_epsilon", "bound_margin_rad", "retreat_after_s", "retreat_first_clearance_m",
                     "goal_rotation_slack_deg", "spin_replan_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ExpertConfigError(f"GlobalExpertConfig.{name} must be >= 0, got {v!r}")
        if self.time_limit_s < self.planner_budget_s:
            raise ExpertConfigError(
                f"GlobalExpertConfig.time_limit_s ({self.time_limit_s!r}) must be >= planner_budget_s ({self.planner_budget_s!r})"
            )
        for name in ("batch_size", "ik_goals", "ik_retries", "smoothing_attempts", "ik_q7_samples", "plan_attempts"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ExpertConfigError(f"GlobalExpertConfig.{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.shortcut_interpolate, int) and self.shortcut_interpolate >= 0):
            raise ExpertConfigError(f"GlobalExpertConfig.shortcut_interpolate must be >= 0, got {self.shortcut_interpolate!r}")
        if not (isinstance(self.near_goals, int) and self.near_goals >= 0):
            raise ExpertConfigError(f"GlobalExpertConfig.near_goals must be >= 0, got {self.near_goals!r}")
        if not (isinstance(self.shortcut_rounds, int) and self.shortcut_rounds >= 0):
            raise ExpertConfigError(f"GlobalExpertConfig.shortcut_rounds must be >= 0, got {self.shortcut_rounds!r}")
        for name in ("bridge_backward", "reverse_sibling", "backward_after_no_plan", "symmetric_grasp", "retreat", "certify_edges", "certify_smoothing", "certify_retry"):
            if not isinstance(getattr(self, name), bool):
                raise ExpertConfigError(f"GlobalExpertConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.termination not in ("iterations", "time"):
            raise ExpertConfigError(f"GlobalExpertConfig.termination must be one of iterations, time, got {self.termination!r}")
        for name in ("max_iterations", "convergence_patience_iterations", "min_iterations", "retreat_after_iterations"):
            v, low = getattr(self, name), 1 if name in ("max_iterations", "convergence_patience_iterations") else 0
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                raise ExpertConfigError(f"GlobalExpertConfig.{name} must be an integer >= {low}, got {v!r}")
        if not (isinstance(self.retry_budget_share, (int, float)) and 0 < self.retry_budget_share <= 1):
            raise ExpertConfigError(f"GlobalExpertConfig.retry_budget_share must be in (0, 1], got {self.retry_budget_share!r}")
        if not self.rewire_factor > 0:
            raise ExpertConfigError(f"GlobalExpertConfig.rewire_factor must be positive, got {self.rewire_factor!r}")
        if self.checker not in PLANNING_CHECKERS:
            raise ExpertConfigError(
                f"GlobalExpertConfig.checker must be one of {', '.join(PLANNING_CHECKERS)}, got {self.checker!r}"
            )
        if isinstance(self.smoothing, dict):
            object.__setattr__(self, "smoothing", SmoothingConfig(**self.smoothing))
        if isinstance(self.verify, dict):
            object.__setattr__(self, "verify", VerifyConfig(**self.verify))

    def with_budget(self, budget_s: float) -> "GlobalExpertConfig":
        """A copy with planner_budget_s = budget_s (time_limit_s raised when needed); in iterations
        mode max_iterations is scaled by budget_s / planner_budget_s as well."""
        import dataclasses

        limit = max(self.time_limit_s, budget_s + (self.time_limit_s - self.planner_budget_s))
        iters = max(1, int(round(self.max_iterations * float(budget_s) / self.planner_budget_s)))
        return dataclasses.replace(self, planner_budget_s=float(budget_s), time_limit_s=float(limit), max_iterations=iters)


#: planning checker name -> "module:Class"; the class is built as Class(obstacles).
PLANNING_CHECKERS = {"spheres": "robot.collision.spheres:SphereChecker"}
