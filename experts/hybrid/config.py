"""Configuration of the Hybrid expert: the SE(3) planner, the fabric controller and the whole solve.

Every config is a frozen dataclass that validates itself; :class:`HybridConfig` nests the other two.
Defaults are the project's choice (fast); the reference's values are named next to each field.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from experts.exceptions import ExpertConfigError
from experts.smoothing import SmoothingConfig
from experts.verify import VerifyConfig


def _positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not value > 0:
            raise ExpertConfigError(f"{owner}.{name} must be > 0, got {value!r}")


def _non_negative(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not value >= 0:
            raise ExpertConfigError(f"{owner}.{name} must be >= 0, got {value!r}")


@dataclass(frozen=True)
class SE3PlannerConfig:
    """OMPL AIT* for the floating gripper in SE(3).

    Attributes:
        budget_s: wall-clock budget of AIT* [s] (reference 5 s, paper 2 s).
        min_time_s: keep improving at least this long after the start [s] (experts/termination.py).
        convergence_patience_s: stop when the best cost has not improved by `convergence_epsilon`
            (relative) for this long after an exact solution [s].
        convergence_epsilon: relative cost improvement that counts as progress.
        xyz_low / xyz_high: position bounds of the gripper [m] (reference [−1, 1]³).
        waypoints: number of poses the solution path is interpolated to (reference 300).
        edge_resolution_m: interpolation step when an edge is collision checked [m] ...
        edge_resolution_rad: ... and [rad]; the finer of the two decides.
        batch_size: AIT* samples per batch.
        simplify: shortcut / smooth the SE(3) path with OMPL's PathSimplifier before interpolating.
        rotation_weight: weight of the rotation angle [rad] against the translation [m] in the
            SE(3) distance that AIT*'s path-length objective sums (OMPL's default 1).
        termination: "iterations" (deterministic: the fields below, counted in AIT* termination
            checks; the Hybrid expert's `time_limit_s` is only a safety cap whose firing records
            `timeout`) or "time" (`budget_s`, `min_time_s`, `convergence_patience_s`).
        max_iterations: iterations mode: AIT* budget in termination checks.
        min_iterations: iterations mode: keep improving at least this many checks after the start.
        convergence_patience_iterations: iterations mode: stop when the best cost has not improved
            by `convergence_epsilon` for this many checks after an exact solution.
    """

    budget_s: float = 1.0
    min_time_s: float = 0.0
    convergence_patience_s: float = 0.05
    convergence_epsilon: float = 0.01
    xyz_low: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    xyz_high: tuple[float, float, float] = (1.0, 1.0, 1.0)
    waypoints: int = 300
    edge_resolution_m: float = 0.01
    edge_resolution_rad: float = 0.05
    batch_size: int = 100
    simplify: bool = True
    rotation_weight: float = 1.0
    termination: str = "iterations"
    max_iterations: int = 5000
    min_iterations: int = 0
    convergence_patience_iterations: int = 300

    def __post_init__(self) -> None:
        for name in ("xyz_low", "xyz_high"):
            try:
                object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
            except (TypeError, ValueError):
                raise ExpertConfigError(f"SE3PlannerConfig.{name} must be 3 numbers, got {getattr(self, name)!r}") from None
        _positive(
            "SE3PlannerConfig",
            budget_s=self.budget_s,
            convergence_patience_s=self.convergence_patience_s,
            edge_resolution_m=self.edge_resolution_m,
            edge_resolution_rad=self.edge_resolution_rad,
            rotation_weight=self.rotation_weight,
        )
        _non_negative("SE3PlannerConfig", min_time_s=self.min_time_s, convergence_epsilon=self.convergence_epsilon)
        if self.waypoints < 2:
            raise ExpertConfigError(f"SE3PlannerConfig.waypoints must be >= 2, got {self.waypoints!r}")
        if self.batch_size < 1:
            raise ExpertConfigError(f"SE3PlannerConfig.batch_size must be >= 1, got {self.batch_size!r}")
        if self.termination not in ("iterations", "time"):
            raise ExpertConfigError(f"SE3PlannerConfig.termination must be one of iterations, time, got {self.termination!r}")
        for name in ("max_iterations", "convergence_patience_iterations", "min_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= (0 if name == "min_iterations" else 1)):
                raise ExpertConfigError(f"SE3PlannerConfig.{name} must be an integer >= "
                                        f"{0 if name == 'min_iterations' else 1}, got {v!r}")
        if len(self.xyz_low) != 3 or len(self.xyz_high) != 3 or any(
            lo >= hi for lo, hi in zip(self.xyz_low, self.xyz_high)
        ):
            raise ExpertConfigError(
                f"SE3PlannerConfig xyz bounds must be 3 values with low < high, got {self.xyz_low!r}, {self.xyz_high!r}"
            )

    def termination_rule(self) -> "TerminationRule":
        """The AIT* stopping rule (experts/termination.py) in this config's mode and units."""
        from experts.termination import TerminationRule

        if self.termination == "iterations":
            return TerminationRule("iterations", maximum=self.max_iterations, minimum=self.min_iterations,
                                   patience=self.convergence_patience_iterations, epsilon=self.convergence_epsilon)
        return TerminationRule("time", maximum=self.budget_s, minimum=self.min_time_s,
                               patience=self.convergence_patience_s, epsilon=self.convergence_epsilon)


#: FabricConfig.energy_metric values.
ENERGY_METRICS = ("pulled_back", "euclidean")
#: HybridExpertConfig.posture_target values.
POSTURE_TARGETS = ("start", "nominal", "none")


@dataclass(frozen=True)
class FabricConfig:
    """Geometric fabric controller (see docs/derivations.md for the equations).

    Attributes:
        dt: integration step [s] (reference 5 ms).
        initial_speed: magnitude of the initial joint velocity [rad/s], along the first attractor
            direction (reference 0.01).
        attractor_gain: gain k of the soft-normalised end-effector attractor [m/s²] (reference 80).
        attractor_sharpness: α of the soft normalisation tanh(α‖x‖) [1/m].
        orientation_gain: gain of each of the two hand-point attractors that carry orientation [m/s²].
        hand_point_offset: distance of the two orientation points from the tool frame [m].
        attractor_metric_far / attractor_metric_near: attractor metric far from / at the goal.
        attractor_metric_radius: length scale of the metric's growth near the goal [m].
        damping_near: joint-space damping within `damping_radius` of the goal [1/s] (reference 80).
        damping_far: joint-space damping far from the goal [1/s].
        damping_radius: [m] (reference 0.2).
        speed_target: end-effector speed above which speed control adds damping [m/s] (reference 0.75).
        speed_gain: extra damping per unit of relative overspeed [1/s].
        barrier_gain: obstacle barrier geometry gain k_b in ẍ = k_b ẋ²/x^p (reference 10).
        barrier_power: p.
        barrier_metric: λ of the barrier metric λ/x [·m].
        barrier_cutoff: obstacle leaves beyond this distance are off [m].
        barrier_margin: safety margin subtracted from every sphere-obstacle distance [m].
        proximity_damping: damping of the approach speed of spheres near obstacles [1/s] (reference 15).
        proximity_radius: [m] (reference 0.2).
        limit_gain / limit_metric / limit_cutoff / limit_margin: the same for joint-limit barriers
            ([rad] distances).
        base_inertia: the identity added to the pulled-back metric.
        speed_limit: joint-space speed limit, max |q̇_j| [rad/s] (reference 1.7).
        curvature_clip: bound on each finite-difference J̇q̇ term [m/s²].
        lookahead: a waypoint counts as reached when every hand point is within this distance [m]
            (reference 0.15; tighter tracking here).
        waypoint_timeout_s: at most this long on one waypoint [s] (reference 0.5).
        settle_timeout_s: at most this long settling on the final pose [s] (reference 4, always run
            in full there; here it stops once converged).
        settle_position_tol: settle ends when the position error is below this [m] (reference 5 mm) ...
        settle_rotation_tol: ... and the rotation error below this [rad].
        settle_speed_tol: ... and max |q̇_j| below this [rad/s].
        collision_abort: stop the rollout when a sphere penetrates an obstacle deeper than this [m].
        posture_gain: gain of the posture leaf, a joint-space attractor toward a posture
            configuration (the start or the nominal posture, HybridExpertConfig.posture_target)
            [rad/s²]; its weight is constant over the rollout (0 switches it off; used only when a
            posture configuration is given).
        posture_metric: its metric (the identity times this; only when not `posture_nullspace`).
        posture_sharpness: α of its soft normalisation [1/rad].
        posture_nullspace: True: the posture acceleration is projected onto the null space of the
            hand points' Jacobian (N = I − Jᵀ(JJᵀ + λI)⁻¹J, λ = `posture_damping`²) and added
            directly, so it moves only the arm's redundancy (elbow), never the hand; False: a plain
            attractor leaf pulled back through the metric (a conservative potential).
        posture_damping: λ of the damped projector [m].
        energy_metric: the metric of the energy the geometry is energised with: "pulled_back"
            (½ q̇ᵀ M q̇, the same M the forcing goes through, with the ½ q̇ᵀ Ṁ q̇ term; the fabric's
            convergence guarantee holds, docs/derivations.md §6) or "euclidean" (½ ‖q̇‖², the
            behaviour before issue 14).
        settle_stall_s: the settle also ends when the error (position + 0.1 m × rotation [rad]) has
            not improved by 0.1 mm for this long [s]; verification then judges the final pose.
        stuck_abort_s: a rollout ends (not converged) once the hand origin has stayed farther than
            `stuck_distance_m` from the last waypoint, has reached no waypoint (within `lookahead`;
            passing one on its timeout does not count) and has not come `stuck_progress_m` closer to
            the last one than its best for this long [s] (simulated); 0: off. A hand that follows a
            plan leading away from the target first (out of a cubby) reaches waypoints, so it is
            not stuck: judged on the target distance alone, the stop cut 4 of 1,000 accepted
            directions of the fidelity bench (3 in cubbies; round 6). Such a rollout cannot pass
            verification's 1 cm nor the rescue's 10 cm reach; measured on the rollouts of
            bench/experts.py's cubby, dresser and merged cubby (20 pairs each): at 2 s 52 of 92 far
            misses stop early (23 % of all rollout steps), 1 of 148 reaching rollouts and none of 61
            within the rescue's reach would be cut; at 1.5 s 55 far misses (27 %), but 3 reaching
            ones, and the fidelity bench lost 2 of 240 trajectories (none at 2 s; docs/benchmarks.md).
        stuck_distance_m / stuck_progress_m: [m], see `stuck_abort_s`.
        max_duration_s: cap on the simulated time of one rollout [s] (the reference's per-waypoint
            timeouts alone allow 300 × 0.5 s).
        self_barrier_gain / self_barrier_metric / self_barrier_cutoff / self_barrier_margin: the
            self-collision barrier leaves, form (5) of docs/derivations.md on the distance between two
            robot spheres (gripper vs link1-link5, fabric.SELF_BARRIER_LINKS); gain 0 switches them off.
    """

    dt: float = 0.005
    initial_speed: float = 0.01
    attractor_gain: float = 80.0
    attractor_sharpness: float = 10.0
    orientation_gain: float = 120.0
    hand_point_offset: float = 0.1
    attractor_metric_far: float = 1.0
    attractor_metric_near: float = 2.0
    attractor_metric_radius: float = 0.1
    damping_near: float = 20.0
    damping_far: float = 20.0
    damping_radius: float = 0.2
    speed_target: float = 0.75
    speed_gain: float = 20.0
    barrier_gain: float = 10.0
    barrier_power: float = 1.0
    barrier_metric: float = 0.5
    barrier_cutoff: float = 0.12
    barrier_margin: float = 0.0
    proximity_damping: float = 15.0
    proximity_radius: float = 0.12
    limit_gain: float = 10.0
    limit_metric: float = 0.5
    limit_cutoff: float = 0.3
    limit_margin: float = 0.01
    base_inertia: float = 0.005
    speed_limit: float = 1.7
    curvature_clip: float = 50.0
    lookahead: float = 0.08
    waypoint_timeout_s: float = 0.5
    settle_timeout_s: float = 4.0
    settle_position_tol: float = 0.005
    settle_rotation_tol: float = 0.087
    settle_speed_tol: float = 0.5
    collision_abort: float = 0.02
    posture_gain: float = 40.0
    posture_metric: float = 0.2
    posture_sharpness: float = 2.0
    posture_nullspace: bool = True
    posture_damping: float = 0.01
    energy_metric: str = "pulled_back"
    settle_stall_s: float = 0.25
    max_duration_s: float = 8.0
    stuck_abort_s: float = 2.0
    stuck_distance_m: float = 0.1
    stuck_progress_m: float = 0.01
    self_barrier_gain: float = 10.0
    self_barrier_metric: float = 0.5
    self_barrier_cutoff: float = 0.05
    self_barrier_margin: float = 0.0

    def __post_init__(self) -> None:
        _positive(
            "FabricConfig",
            dt=self.dt,
            attractor_sharpness=self.attractor_sharpness,
            hand_point_offset=self.hand_point_offset,
            attractor_metric_far=self.attractor_metric_far,
            attractor_metric_near=self.attractor_metric_near,
            attractor_metric_radius=self.attractor_metric_radius,
            damping_radius=self.damping_radius,
            speed_target=self.speed_target,
            barrier_power=self.barrier_power,
            barrier_cutoff=self.barrier_cutoff,
            proximity_radius=self.proximity_radius,
            limit_cutoff=self.limit_cutoff,
            base_inertia=self.base_inertia,
            speed_limit=self.speed_limit,
            curvature_clip=self.curvature_clip,
            lookahead=self.lookahead,
            waypoint_timeout_s=self.waypoint_timeout_s,
            settle_timeout_s=self.settle_timeout_s,
            settle_position_tol=self.settle_position_tol,
            settle_rotation_tol=self.settle_rotation_tol,
            settle_speed_tol=self.settle_speed_tol,
            settle_stall_s=self.settle_stall_s,
            max_duration_s=self.max_duration_s,
            self_barrier_cutoff=self.self_barrier_cutoff,
            stuck_progress_m=self.stuck_progress_m,
        )
        _non_negative("FabricConfig", stuck_abort_s=self.stuck_abort_s, stuck_distance_m=self.stuck_distance_m)
        _non_negative(
            "FabricConfig",
            self_barrier_gain=self.self_barrier_gain,
            self_barrier_metric=self.self_barrier_metric,
            self_barrier_margin=self.self_barrier_margin,
            initial_speed=self.initial_speed,
            attractor_gain=self.attractor_gain,
            orientation_gain=self.orientation_gain,
            damping_near=self.damping_near,
            damping_far=self.damping_far,
            speed_gain=self.speed_gain,
            barrier_gain=self.barrier_gain,
            barrier_metric=self.barrier_metric,
            barrier_margin=self.barrier_margin,
            proximity_damping=self.proximity_damping,
            limit_gain=self.limit_gain,
            limit_metric=self.limit_metric,
            limit_margin=self.limit_margin,
            collision_abort=self.collision_abort,
            posture_gain=self.posture_gain,
            posture_metric=self.posture_metric,
            posture_sharpness=self.posture_sharpness,
            posture_damping=self.posture_damping,
        )
        if not isinstance(self.posture_nullspace, bool):
            raise ExpertConfigError(f"FabricConfig.posture_nullspace must be a bool, got {self.posture_nullspace!r}")
        if self.energy_metric not in ENERGY_METRICS:
            raise ExpertConfigError(
                f"FabricConfig.energy_metric must be one of {', '.join(ENERGY_METRICS)}, got {self.energy_metric!r}"
            )
        if self.dt > 0.05:
            raise ExpertConfigError(f"FabricConfig.dt must be <= 0.05 s for explicit integration, got {self.dt!r}")


def _nested_configs(config: "HybridExpertConfig") -> None:
    """Turn the nested configs given as mappings of their fields into their dataclasses (in place)."""
    for name, cls in (
        ("planner", SE3PlannerConfig),
        ("fabric", FabricConfig),
        ("smoothing", SmoothingConfig),
        ("verify", VerifyConfig),
    ):
        value = getattr(config, name)
        if isinstance(value, Mapping):
            try:
                value = cls(**dict(value))
            except TypeError as exc:
                raise ExpertConfigError(f"HybridExpertConfig.{name}: {exc}") from None
            object.__setattr__(config, name, value)
        if not isinstance(value, cls):
            raise ExpertConfigError(
                f"HybridExpertConfig.{name} must be a {cls.__name__} or a mapping, got {type(value).__name__}"
            )


@dataclass(frozen=True)
class HybridExpertConfig:
    """The whole Hybrid solve (registered config of the ``hybrid`` expert).

    Nested configs may be given as mappings of their fields (e.g. from YAML).

    Attributes:
        planner: the SE(3) AIT* settings.
        fabric: the fabric controller settings.
        smoothing: spline smoothing / retiming to 50 steps (experts.smoothing).
        verify: verification thresholds (experts.verify).
        time_limit_s: hard wall-clock limit of one solve (plan, rollout, smoothing, verification)
            [s]; the planner's termination condition is bounded by what is left of it and the later
            stages check it before they start; past it the outcome is `timeout`.
        planner_margin_m: clearance the floating gripper keeps from obstacles while planning [m]
            (room for the arm and for the fabric's tracking error).
        planner_margin_taper_m: the margin tapers linearly to 0 within this distance of the start
            and goal positions [m] (end poses may sit closer than the margin to an obstacle).
        planner_margin_budget_share: share of the planner budget spent with the margin; when that
            finds no path the rest of the budget plans without it.
        smoothing_points: fabric configurations handed to the smoother (evenly in joint-space arc
            length; the start and the final configuration are kept exactly).
        smoothing_refinements: when the smoothed trajectory fails verification only by a collision,
            smooth again with twice the knots, up to this many times.
        refine_invalid_smoothing: in pass 1, refine also when the smoothing found no valid curve at
            all (not even the polyline through its knots is free by the fabric's spheres); False
            (default): such a rollout is left to the rescue pass, which smooths it with the mesh
            fallback (and refines that). Measured on cubby + dresser, 40 pairs of bench/experts.py:
            2 of 24 such pass-1 refinements were accepted, at 16 % of the solve CPU.
        reuse_plan_backward: in `solve_pair`, the backward direction follows the forward SE(3) path
            reversed instead of planning again (the SE(3) problem is symmetric).
        posture_target: the configuration of the fabric's posture leaf: "start" (the problem's
            start configuration: the rollout keeps the start's redundancy branch), "nominal"
            (NEUTRAL_CONFIG) or "none" (no posture leaf). Never the goal candidate's configuration
            (an IK branch the hand attractor need not agree with).
        symmetric_grasp: a target T and T·Rz(π) about the approach axis are the same grasp
            (experts.grasp): for a goal given as a bare pose the SE(3) plan goes to the twin nearer
            the start's hand rotation (a goal with a configuration is planned to as it is),
            verification judges the final pose against the nearer twin, and the outcome's
            target_pose is the one reached.
        gripper_retreat_m: the last SE(3) attempt (without margin) plans between the start and goal
            poses backed out along the gripper's approach axis by up to this much [m] (until 3 cm
            clearance; each retreat pose collision-free), joined by the straight retreat segments
            (0: plan between the poses themselves).
        gripper_retreat_always: plan between the retreat poses in every attempt, not only the last.
        fallback_rollouts: when a rollout misses the target, collides, or its smoothed trajectory
            fails verification, try the next fabric variant (waypoints without the posture leaf,
            then the target pose alone with and without posture); 0 keeps only the first rollout.
            Every variant is the fabric reaching the target itself, verified in full.
        certify_smoothing: the smoothing's checks are certified over the whole motion by the sphere
            form of verification's rule (robot.collision.certify.SphereCertifier).
        smoothing_margin_m: sphere clearance [m] the certified smoothing keeps (default 0: the
            motion is certified sphere-free; the fabric's rollouts pass closer to obstacles in the
            sphere model, which is up to 27 mm fatter than the meshes, than a sphere margin allows,
            and verification still demands the mesh margin); None: verify.clearance_margin_m.
            Each sphere's requirement is capped at half its clearance at the two ends.
        smoothing_mesh_fallback: when the smoothing finds no curve valid by the fabric's spheres
            and the sphere certificate (the spheres, up to 27 mm fatter than the meshes, cannot
            certify a departure from an end sitting in a pocket), smooth once more checking the
            joint limits per configuration and certifying every checked polyline by verification's
            own rule (experts.verify.certified_env at `verify.clearance_margin_m`: spheres first,
            then the meshes). Measured: 13 of the 14 Hybrid env_collision failures of the fidelity
            bench were such smoothing rejections of trajectories that verification accepts.
        convergence_candidates: a rollout that stopped short of the target (settle stalled or its
            step budget ran out) within `convergence_reach_m` and `convergence_reach_deg` is
            finished by a straight joint segment to the IK solution nearest its end (robot.ik.ranked_ik,
            at most `convergence_max_joint_rad` in every joint), free by the fabric's spheres or
            certified like the smoothing fallback; up to this many candidates are tried (0: off).
        convergence_reach_m: [m] ...
        convergence_reach_deg: ... [deg] of the rollout's final error to the target.
        convergence_max_joint_rad: [rad] the largest joint move of the segment.
        replans: when both passes over the variants accepted nothing, plan this direction again
            (a fresh SE(3) plan, OMPL seeded from a child of the solve's rng) and follow it, up to
            this many times (0: off).
        rescue_max_rotation_deg: an outcome of the rescue pass or of a replan whose hand turns more
            than this [deg] in all (robot hand rotation travelled) is not kept (measured on 1,000
            directions without the cap: 18 of 968 accepted turned > 270°, mean hand rotation 112°).
        goal_posture_first: the first rollout follows the planned poses with the plain posture
            attractor toward the goal's own configuration (a posture-rule solution, when it reaches
            the pose planned to), the start-posture rollout second; False: the start posture first.
            Measured on 200 directions of the fidelity bench (every variant run): the goal-posture
            rollout is accepted in 157 against 128 and, where both are, turns the hand 86° against 94°.
        rotation_retry_deg: when the first accepted rollout of pass 1 turns the hand more than this
            [deg], the remaining variants run as well and the accepted one turning least is kept
            (inf: the first accepted is kept).
        rescue_first_accepted: the rescue pass stops, like pass 1, at its first accepted outcome
            turning the hand at most `rotation_retry_deg`; False: it runs every variant and keeps
            the least-turning accepted one (the rule before round 5).
        replan_rotation_deg: the `replans` also run when the outcome kept from the given plan turns
            the hand more than this [deg] (not only when it accepted nothing), and the accepted
            outcome turning least is kept (inf, the default: replans only for failures). Measured
            at 150° on the fidelity bench's 200 directions: hand rotation 101 → 99°, 7 directions
            changed, solve CPU time +55 % (load 7.4 against 3.9; the throughput floor is 10,000
            accepted per core-hour and the default runs ≈ 11,000), so it stays off.
    """

    planner: SE3PlannerConfig = field(default_factory=SE3PlannerConfig)
    fabric: FabricConfig = field(default_factory=FabricConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    time_limit_s: float = 10.0
    planner_margin_m: float = 0.01
    planner_margin_taper_m: float = 0.1
    planner_margin_budget_share: float = 0.5
    smoothing_points: int = 12
    smoothing_refinements: int = 2
    reuse_plan_backward: bool = True
    posture_target: str = "start"
    symmetric_grasp: bool = True
    fallback_rollouts: int = 3
    gripper_retreat_m: float = 0.15
    gripper_retreat_always: bool = True
    certify_smoothing: bool = True
    smoothing_margin_m: float | None = 0.0
    smoothing_mesh_fallback: bool = True
    convergence_candidates: int = 4
    convergence_reach_m: float = 0.1
    convergence_reach_deg: float = 90.0
    convergence_max_joint_rad: float = 1.0
    replans: int = 2
    rescue_max_rotation_deg: float = 270.0
    goal_posture_first: bool = True
    rotation_retry_deg: float = 150.0
    rescue_first_accepted: bool = True
    refine_invalid_smoothing: bool = False
    replan_rotation_deg: float = float("inf")

    def __post_init__(self) -> None:
        if self.smoothing_margin_m is not None and not 0 <= self.smoothing_margin_m <= 0.1:
            raise ExpertConfigError(f"HybridExpertConfig.smoothing_margin_m must be in [0, 0.1] or None, got {self.smoothing_margin_m!r}")
        _nested_configs(self)
        _non_negative("HybridExpertConfig", planner_margin_m=self.planner_margin_m, gripper_retreat_m=self.gripper_retreat_m)
        _positive("HybridExpertConfig", planner_margin_taper_m=self.planner_margin_taper_m, time_limit_s=self.time_limit_s)
        if not 0 < self.planner_margin_budget_share <= 1:
            raise ExpertConfigError(
                f"HybridExpertConfig.planner_margin_budget_share must be in (0, 1], got {self.planner_margin_budget_share!r}"
            )
        if self.posture_target not in POSTURE_TARGETS:
            raise ExpertConfigError(
                f"HybridExpertConfig.posture_target must be one of {', '.join(POSTURE_TARGETS)}, got {self.posture_target!r}"
            )
        _positive("HybridExpertConfig", convergence_reach_m=self.convergence_reach_m,
                  convergence_reach_deg=self.convergence_reach_deg, convergence_max_joint_rad=self.convergence_max_joint_rad,
                  rescue_max_rotation_deg=self.rescue_max_rotation_deg, rotation_retry_deg=self.rotation_retry_deg,
                  replan_rotation_deg=self.replan_rotation_deg)
        for name in ("convergence_candidates", "replans"):
            n = getattr(self, name)
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 0):
                raise ExpertConfigError(f"HybridExpertConfig.{name} must be an integer >= 0, got {n!r}")
        for name in ("symmetric_grasp", "reuse_plan_backward", "gripper_retreat_always", "smoothing_mesh_fallback",
                     "goal_posture_first", "rescue_first_accepted", "refine_invalid_smoothing"):
            if not isinstance(getattr(self, name), bool):
                raise ExpertConfigError(f"HybridExpertConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if not (isinstance(self.fallback_rollouts, int) and 0 <= self.fallback_rollouts <= 4):
            raise ExpertConfigError(f"HybridExpertConfig.fallback_rollouts must be 0..4, got {self.fallback_rollouts!r}")
        if not (isinstance(self.smoothing_refinements, int) and self.smoothing_refinements >= 0):
            raise ExpertConfigError(f"HybridExpertConfig.smoothing_refinements must be >= 0, got {self.smoothing_refinements!r}")
        if self.smoothing_points < 4:
            raise ExpertConfigError(f"HybridExpertConfig.smoothing_points must be >= 4, got {self.smoothing_points!r}")

    def with_budget(self, budget_s: float) -> "HybridExpertConfig":
        """A copy with the SE(3) planner budget set to `budget_s` [s] (time limit raised to fit)."""
        planner = replace(self.planner, budget_s=float(budget_s))
        limit = max(self.time_limit_s, float(budget_s) + 5.0)
        return replace(self, planner=planner, time_limit_s=limit)
