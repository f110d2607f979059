"""The Hybrid expert: SE(3) AIT* for the floating gripper → geometric fabric rollout from the start
configuration → collision-aware spline smoothing to 50 steps → full verification.

Stages (timings per stage are returned by :meth:`HybridExpert.solve_pair_with_timings`):

1. **plan**: :func:`experts.hybrid.se3_planner.plan_se3` from FK(start config) to the target pose,
   gripper-only collision (:class:`experts.hybrid.gripper.GripperChecker`, keeping
   `planner_margin_m`, tapered to 0 within `planner_margin_taper_m` of the two end poses, for
   `planner_margin_budget_share` of the budget, then without margin for the rest), interpolated to
   `planner.waypoints` poses.
2. **rollout**: :class:`experts.hybrid.fabric.FabricController` follows the poses from the start
   configuration and settles on the target (the last pose is the requested target itself).
3. **smoothing**: `smoothing_points` configurations of the dense rollout (evenly in joint-space arc
   length) go to :func:`experts.smoothing.smooth_path`, collision-checked along the continuous
   spline with the fabric's sphere model, retimed under the velocity/acceleration limits to 50 steps.
4. **verify**: :func:`experts.verify.verify` (mesh ensemble, self collision, limits, the final pose
   against the *requested* target within 1 cm / 15°, volumes, jerk).

Posture and symmetric grasps: the fabric's posture leaf pulls (in the hand Jacobian's null space,
with a constant weight) toward the start configuration (`posture_target`), never toward the goal
candidate's IK branch. With `symmetric_grasp` the SE(3) plan goes to the twin of the target (T or
T·Rz(π), experts.grasp) nearer the start's hand rotation when the goal is a bare pose (scene
candidates come with the twin the posture rule chose); verification judges the final pose
against the nearer twin and the outcome's `target_pose` is the one reached.

The rollout variants (:meth:`HybridExpert._variants`) start, for a goal with a configuration on the
pose planned to, with the goal-posture attractor (`goal_posture_first`); when the first accepted
one turns the hand more than `rotation_retry_deg`, the others run too and the least-turning
accepted one is kept. When a rollout fails, the fallback variants follow (`fallback_rollouts`); when all of them fail, a
rescue pass runs them again with a certified straight joint segment that finishes a rollout that
stopped short of the target (IK nearest its end) and with the smoothing's fallback to
verification's own certificate (stopping at its first accepted outcome within
`rotation_retry_deg`: `rescue_first_accepted`), then up to `replans` fresh SE(3) plans
(docs/derivations.md §6). In pass 1 a rollout whose smoothing finds no free curve at all is not
refined (`refine_invalid_smoothing`): the rescue pass smooths it with the mesh fallback.
The first pass alone decides wherever it succeeds, so those trajectories are the same as without
the rescue. `replan_rotation_deg` (off by default) runs the replans also for an accepted outcome
turning the hand more than it, keeping the least-turning one.

`solve_pair` plans once and uses the SE(3) path forward and reversed (the floating-gripper problem is
symmetric; when forward went to the flipped twin, the reversed path is flipped as well, so it starts
at the backward start's own hand pose); each direction has its own rollout, smoothing and verification. As in the Global expert,
`plan_time_s` is the planner's wall time (the same for both outcomes of a pair) and `total_time_s` is
each outcome's share: half of the shared work (scene setup, planning) plus its own stages.

Hard limit: every solve runs under `time_limit_s`. The planner's termination condition never passes
the deadline, the rollout is bounded in steps (and takes milliseconds), and every later stage checks
the deadline before it starts; past it the outcome is `timeout`. A C++ call that never returns cannot
be interrupted in-process: datagen's task-level watchdog covers that.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from experts import result as rc
from experts.grasp import flip, nearer_twin
from experts.hybrid.config import FabricConfig, HybridExpertConfig, SE3PlannerConfig
from experts.hybrid.fabric import COLLISION, DIVERGED, FabricController, FabricResult, robot_clearance
from experts.hybrid.gripper import GripperChecker
from experts.hybrid.se3_planner import plan_se3
from experts.metrics import trajectory_metrics
from experts.result import ExpertOutcome
from experts.smoothing import interpolate_path, smooth_path
from experts.verify import finger_width_of, target_pose_for, verify_report, within_limits
from robot.collision.scene_checks import SceneCheckers
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG
from robot.ik import ranked_ik
from robot.kinematics import eef_pose
from robot.transforms import matrix_to_pose7

__all__ = ["FabricConfig", "HybridExpert", "HybridExpertConfig", "SE3PlannerConfig", "StageTimings"]


@dataclass
class StageTimings:
    """Wall time per stage [s] of one solve (plan shared by both directions of a pair)."""

    setup: float = 0.0
    plan: float = 0.0
    rollout: list[float] = field(default_factory=list)
    smoothing: list[float] = field(default_factory=list)
    verify: list[float] = field(default_factory=list)
    fabric_steps: list[int] = field(default_factory=list)
    fabric_status: list[str] = field(default_factory=list)
    fabric_errors: list[tuple[float, float, float]] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "setup_s": self.setup,
            "plan_s": self.plan,
            "rollout_s": list(self.rollout),
            "smoothing_s": list(self.smoothing),
            "verify_s": list(self.verify),
            "fabric_steps": list(self.fabric_steps),
            "fabric_status": list(self.fabric_status),
            "fabric_errors": [list(e) for e in self.fabric_errors],
        }


class _Scene:
    """Everything built once per obstacle set: fabric, and from one
    :class:`~robot.collision.scene_checks.SceneCheckers` (``checks``) the gripper checker, the
    verification's screen and the mesh ensemble (lazily); `checks`: one already built for these
    obstacles at this finger width (the candidates'), used when it serves them."""

    def __init__(self, obstacles, config: HybridExpertConfig, finger_width: float = FINGER_WIDTH,
                 checks: SceneCheckers | None = None):
        serves = checks is not None and checks.serves(obstacles, finger_width)
        self.checks = checks if serves else SceneCheckers(obstacles, finger_width)
        self.obstacles = obstacles
        self.config = config
        self.finger_width = self.checks.finger_width
        self.fabric = FabricController(obstacles, config.fabric)
        self._certifier = None
        self.memo: dict = {}

    def cached(self, key: tuple, compute):
        """`compute()`'s value, computed once per `key` while :attr:`memo` lives (one solve or pair,
        :meth:`HybridExpert._scene` clears it): rollouts, smoothings and verifications are pure
        functions of their inputs, and the rescue pass repeats the first pass's rollouts (and the
        smoothing of those that reached), so the same work is not done twice (bit-identical)."""
        if key not in self.memo:
            self.memo[key] = compute()
        return self.memo[key]

    @property
    def gripper_exact(self) -> GripperChecker:
        """The floating gripper's exact checker (margin 0, at the scene's finger width)."""
        return self.checks.get("gripper_exact", lambda: GripperChecker(self.obstacles, margin=0.0, finger_width=self.finger_width))

    def certify_fn(self, ends: np.ndarray):
        """The smoothing's polyline certificate (sphere form, margin capped by the clearance of `ends` (E, 7)), or None."""
        c = self.config
        if not c.certify_smoothing:
            return None
        if self._certifier is None:
            from robot.collision.certify import SphereCertifier

            margin = c.verify.clearance_margin_m if c.smoothing_margin_m is None else c.smoothing_margin_m
            self._certifier = SphereCertifier(self.screen, margin)
        return self._certifier.with_ends(ends)

    @property
    def screen(self):
        """Sphere screen of the verification (experts.verify.self_screen_checker's checker), built lazily."""
        return self.checks.screen

    @property
    def ensemble(self):
        return self.checks.ensemble

    @property
    def _ensemble(self):
        """The mesh ensemble if it was built, else None."""
        return self.checks.peek("ensemble")

    def is_valid(self, q: np.ndarray) -> np.ndarray:
        """Within the real limits and free by the fabric's spheres, bool (B,)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        ok = within_limits(q)
        if ok.any():
            ok[ok] = robot_clearance(self.fabric, q[ok]) > 0.0
        return ok


def _free(scene: _Scene, q: np.ndarray) -> np.ndarray:
    """Within the real limits and free by the fabric's spheres with the fingers at the scene's
    `finger_width`, bool (B,) for configurations q (B, 7) [rad]."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    ok = within_limits(q)
    if ok.any():
        ok[ok] = robot_clearance(scene.fabric, q[ok], scene.finger_width) > 0.0
    return ok


def _key(*arrays) -> bytes:
    """A memo key of arrays (or None): shapes and float64 bytes, so equal inputs give equal keys."""
    parts = []
    for a in arrays:
        if a is None:
            parts.append(b"-")
        else:
            a = np.ascontiguousarray(a, dtype=np.float64)
            parts.append(repr(a.shape).encode() + a.tobytes())
    return b"|".join(parts)


def _frozen(roll: FabricResult) -> FabricResult:
    """`roll` with its path made read-only: a memoised rollout is handed out again, so nothing may
    change it in place."""
    roll.path.flags.writeable = False
    return roll


def _read_only(path: np.ndarray | None) -> np.ndarray | None:
    """`path` (a memoised value) made read-only."""
    if path is not None:
        path.flags.writeable = False
    return path


def _own_copy(smoothed):
    """A SmoothedPath handed out of the memo with a trajectory of its own (outcomes own theirs)."""
    return dataclasses.replace(smoothed, trajectory=smoothed.trajectory.copy())


def _rollout_codes(roll: FabricResult, tol) -> tuple[str, ...]:
    """The failure codes of a rollout against verification's tolerances `tol` (VerifyConfig): ()
    when it reached its last waypoint within them."""
    if roll.status == COLLISION:
        return (rc.ENV_COLLISION,)
    if roll.status == DIVERGED:
        return (rc.NO_PLAN,)
    codes = []
    if roll.position_error > tol.position_tolerance_m:
        codes.append(rc.MISS_POSITION)
    if np.degrees(roll.rotation_error) > tol.orientation_tolerance_deg:
        codes.append(rc.MISS_ORIENTATION)
    return tuple(codes)


def _mesh_certify(scene: _Scene, problem, verify_config, sphere_cert):
    """A polyline certificate (N, 7) -> bool: `sphere_cert` (or True without one), else
    experts.verify.certified_env at `verify_config.clearance_margin_m` (the sphere stage, then the
    meshes; the rule verification applies to the stored trajectory, capped by the polyline's ends).
    It passes where the fat spheres cannot certify a departure from an end in a pocket."""
    from experts.verify import certified_env

    def certify(poly: np.ndarray) -> bool:
        if sphere_cert is not None and sphere_cert(poly):
            return True
        cert = certified_env(poly, problem.obstacles, margin_m=verify_config.clearance_margin_m, spheres=scene.screen,
                             get_ensemble=lambda: scene.ensemble, max_depth=verify_config.certify_max_depth)
        return cert.code is None

    return certify


def _nearest_solutions(q: np.ndarray, poses: np.ndarray, newton_steps: int = 30) -> np.ndarray:
    """IK solutions (M, 7) [rad] of poses (P, 4, 4) near the configuration q (7,), nearest first by the
    largest joint difference: the damped least-squares descents from q onto each pose
    (robot.ik_refine.newton_refine, kept when within the limits and on the pose to 1e-5 m / rad),
    then every closed-form solution over robot.ik.ranked_ik's q7 sweep."""
    from robot.ik_refine import newton_refine, pose_error

    local = newton_refine(np.repeat(q[None], poses.shape[0], axis=0), poses, steps=newton_steps)
    dp, dr = pose_error(local, poses)
    local = local[(dp < 1e-5) & (dr < 1e-5) & within_limits(local)]
    sols, _ = ranked_ik(poses, q)
    sols = np.concatenate([local, sols[np.argsort(np.abs(sols - q).max(axis=1), kind="stable")]])
    return sols


def _seed_ompl(seed: int) -> None:
    """ompl.util.RNG.setSeed, silencing the error OMPL logs once sampling has started (it applies anyway)."""
    from ompl import util as ou

    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed))
    finally:
        ou.setLogLevel(level)


def _seed_of(rng) -> int | None:
    return None if rng is None else int(rng.integers(1, 2**31 - 1))


def _knots(path: np.ndarray, n: int) -> np.ndarray:
    """n configurations of a dense path (T, 7), evenly in joint-space arc length, ends kept exactly."""
    if path.shape[0] <= n:
        return path
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return path[[0, -1]]
    idx = np.searchsorted(s, np.linspace(0.0, s[-1], n))
    idx = np.unique(np.clip(idx, 0, path.shape[0] - 1))
    idx[0], idx[-1] = 0, path.shape[0] - 1
    return path[np.unique(idx)]


class HybridExpert:
    """The Hybrid expert (registered as ``hybrid``).

    Args:
        config: :class:`HybridExpertConfig` (defaults when None).
    """

    name = "hybrid"

    def __init__(self, config: HybridExpertConfig | None = None) -> None:
        self.config = config if config is not None else HybridExpertConfig()
        self._warm = False
        self._last_scene: _Scene | None = None

    def _scene(self, obstacles, finger_width: float = FINGER_WIDTH, checks: SceneCheckers | None = None) -> _Scene:
        """The per-scene objects, reused while the same Obstacles object comes back (the pairs of
        one scene share it): checkers, fabric and mesh ensemble are built once per scene. `checks`:
        a SceneCheckers already built for this scene (datagen's solver hands the candidates' one);
        used only if it serves the request. Its :attr:`_Scene.memo` starts empty (one solve or pair)."""
        last = self._last_scene
        if last is not None and last.checks.serves(obstacles, finger_width):
            last.memo.clear()
            return last
        self._last_scene = _Scene(obstacles, self.config, finger_width, checks)
        return self._last_scene

    def warmup(self) -> None:
        """Compile (or load from numba's on-disk cache) the fabric and checker kernels.

        Called before the first solve's clock starts, so a cold compile (tens of seconds on a fresh
        install, well under a second from the cache) never counts against `time_limit_s`.
        """
        if self._warm:
            return
        from ompl import base, geometric, util  # noqa: F401 - imported for the cost: the SE(3) planner's

        from experts.smoothing import warm_up
        from robot.constants import NEUTRAL_CONFIG
        from robot.primitives import Cuboid, Obstacles

        warm_up()  # the retiming's libraries (toppra, scipy.interpolate)
        q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
        box = Cuboid(center=np.array([2.0, 2.0, 2.0]), dims=np.array([0.1, 0.1, 0.1]))
        scene = _Scene(Obstacles.from_primitives([box]), self.config)
        scene.fabric.rollout(q0, eef_pose(q0)[None], posture_config=q0)
        scene.is_valid(q0[None])
        scene.gripper_exact.gripper_collision(eef_pose(q0)[None])
        GripperChecker(scene.obstacles, margin=0.01, taper_points=q0[None, :3]).state_collision(0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0)
        self._warm = True

    # -- stages ----------------------------------------------------------------------------------
    def plan(self, scene: _Scene, start_pose: np.ndarray, goal_pose: np.ndarray, deadline: float,
             seed: int | None = None):
        """SE(3) waypoints (N, 4, 4) or None, the planner's wall time [s], and whether it hit the deadline.

        `seed` (≥ 1) seeds OMPL's RNG first (same seed, same samples). With
        `planner.termination == "iterations"` the attempts' budgets are shares of
        `planner.max_iterations` and the deadline is only a safety cap (deterministic); with "time"
        they are shares of `planner.budget_s`.
        """
        if seed is not None:
            _seed_ompl(seed)
        t0 = time.perf_counter()
        pc = self.config.planner
        by_iterations = pc.termination == "iterations"
        budget_s = np.inf if by_iterations else pc.budget_s  # iterations mode: the deadline alone bounds time
        budget = min(budget_s, deadline - t0)
        if budget <= 0:
            return None, 0.0, True
        ends = np.stack([start_pose, goal_pose])
        if np.any(scene.gripper_exact.gripper_collision(ends)):
            return None, time.perf_counter() - t0, False
        waypoints = None
        margins = (self.config.planner_margin_m, 0.0) if self.config.planner_margin_m > 0 else (0.0,)
        for i, margin in enumerate(margins):
            left = min(budget_s, deadline - t0) - (time.perf_counter() - t0)
            share = left * self.config.planner_margin_budget_share if i + 1 < len(margins) else left
            if share <= 0:
                break
            first_iters = int(round(pc.max_iterations * self.config.planner_margin_budget_share))
            limits = {"deadline": deadline, "max_iterations": (first_iters if i + 1 < len(margins) else
                                                               pc.max_iterations - first_iters * i)}
            checker = GripperChecker(
                scene.obstacles, margin=margin, taper_points=ends[:, :3, 3], taper_radius=self.config.planner_margin_taper_m,
                finger_width=scene.finger_width,
            )
            if (i + 1 == len(margins) or self.config.gripper_retreat_always) and self.config.gripper_retreat_m > 0:
                # last attempt: plan between the poses backed out along the approach axis
                waypoints = self._plan_with_retreat(scene, start_pose, goal_pose, checker, share, **limits)
            else:
                waypoints = plan_se3(start_pose, goal_pose, checker.gripper_collision, self.config.planner, budget_s=share,
                                     state_collision_fn=checker.state_collision, **limits)
            if waypoints is not None:
                break
        elapsed = time.perf_counter() - t0
        return waypoints, elapsed, waypoints is None and time.perf_counter() >= deadline

    def _variants(self, problem, waypoints, goal_pose):
        """(waypoints, posture config, null-space posture) of the rollouts tried in order (see
        `fallback_rollouts`): the planned poses with the posture leaf toward `posture_target` (in the
        hand Jacobian's null space), then the planned poses and the target pose alone with a plain,
        constant-weight posture attractor toward the goal's own configuration (when it reaches the
        pose planned to: its minimum is the hand attractor's, a conservative potential), then the
        target pose alone and the planned poses without posture. With `goal_posture_first` (and a
        goal configuration on the planned pose) the planned poses toward the goal's configuration
        come first, before the start posture."""
        target = waypoints[-1:]
        posture = self._posture_config(problem)
        goal_config = getattr(problem.goal, "config", None)
        if goal_config is not None and not np.allclose(eef_pose(np.asarray(goal_config)[None])[0], goal_pose, atol=1e-6):
            goal_config = None  # it reaches the other twin
        variants = [(waypoints, posture, True)]
        if goal_config is not None:
            goal_first = [(waypoints, goal_config, False)]
            variants = goal_first + variants if self.config.goal_posture_first else variants + goal_first
            variants += [(target, goal_config, False)]
        variants += [(target, None, True)]
        if posture is not None:
            variants += [(waypoints, None, True)]  # only with fallback_rollouts = 4 (measured: no gain in cubby)
        return variants[: 1 + self.config.fallback_rollouts]

    def _posture_config(self, problem) -> np.ndarray | None:
        """The posture leaf's configuration (7,) by `posture_target`, or None."""
        which = self.config.posture_target
        if which == "start":
            return np.asarray(problem.start_config, dtype=np.float64)
        if which == "nominal":
            return np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
        return None

    def _retreat_poses(self, scene: _Scene, pose: np.ndarray, step: float = 0.01) -> np.ndarray:
        """Poses (K, 4, 4), K ≥ 1, backing the gripper out along −z of `right_gripper` from `pose`:
        collision-free by the exact gripper check, until its clearance reaches 3 cm or it moved
        `gripper_retreat_m`."""
        n = int(np.ceil(self.config.gripper_retreat_m / step))
        poses = np.repeat(np.asarray(pose, dtype=np.float64)[None], n + 1, axis=0)
        poses[:, :3, 3] -= np.arange(n + 1)[:, None] * step * pose[:3, 2]
        clear = scene.gripper_exact.clearance(poses)
        bad = np.flatnonzero(clear < 0.0)
        end = (bad[0] - 1) if bad.size else n
        ok = np.flatnonzero(clear[: end + 1] >= 0.03)
        if ok.size:
            end = ok[0]
        return poses[: max(end, 0) + 1]

    def _plan_with_retreat(self, scene: _Scene, start_pose, goal_pose, checker: GripperChecker, budget_s: float,
                           **limits):
        """SE(3) plan between the retreat ends of start and goal, joined to the retreats
        (`limits`: plan_se3's max_iterations / deadline)."""
        a = self._retreat_poses(scene, start_pose)
        b = self._retreat_poses(scene, goal_pose)
        mid = plan_se3(a[-1], b[-1], checker.gripper_collision, self.config.planner, budget_s=budget_s,
                       state_collision_fn=checker.state_collision, **limits)
        if mid is None:
            return None
        return np.concatenate([a[:-1], mid, b[::-1][1:]])

    def _follow(self, direction, problem, scene: _Scene, waypoints, plan_s, shared_s, deadline, timings: StageTimings,
                rng: np.random.Generator | None = None):
        """Rollout, smoothing and verification of one direction: :meth:`_follow_plan` on the given
        SE(3) plan and, while it accepted nothing or what it kept turns the hand more than
        `replan_rotation_deg` (and did not time out), on up to `replans` fresh plans of this
        direction (OMPL seeded from a child of `rng`, `rng.spawn`, which leaves the stream of `rng`
        itself untouched); of the accepted outcomes the one turning the hand least is kept. When all
        fail, the first variant's failure on the given plan is returned."""
        c = self.config
        t0 = time.perf_counter()
        best, first, timed_out = self._follow_plan(direction, problem, scene, waypoints, plan_s, timings, deadline)

        def more(b) -> bool:
            return b is None or b.metrics["ee_rotation_deg"] > c.replan_rotation_deg

        child = rng.spawn(1)[0] if rng is not None and c.replans > 0 else None
        for _ in range(c.replans if more(best) and not timed_out else 0):
            start_pose = eef_pose(np.asarray(problem.start_config, dtype=np.float64))
            fresh, plan_r, hit = self.plan(scene, start_pose, self._goal_pose(problem), deadline, _seed_of(child))
            timings.plan += plan_r
            if fresh is None:
                if hit:
                    break
                continue
            out, _, timed_out = self._follow_plan(direction, problem, scene, fresh, plan_s, timings, deadline,
                                                  fresh_plan=True)
            if out is not None and (best is None or out.metrics["ee_rotation_deg"] < best.metrics["ee_rotation_deg"]):
                best = out
            if not more(best) or timed_out:
                break
        total = shared_s + time.perf_counter() - t0
        if best is not None:
            return ExpertOutcome(direction, True, (), best.trajectory, plan_s, total, best.metrics,
                                 target_pose=best.target_pose)
        return ExpertOutcome.failure(
            direction, first.error_codes, plan_time_s=plan_s, total_time_s=total, trajectory=first.trajectory,
            metrics=first.metrics,
        )

    def _follow_plan(self, direction, problem, scene: _Scene, waypoints, plan_s, timings, deadline,
                     fresh_plan: bool = False):
        """The fallback rollouts of one SE(3) plan: (accepted outcome or None, first outcome, timed out).

        Pass 1: each variant's outcome is final when accepted and it turns the hand at most
        `rotation_retry_deg`; otherwise the next variant runs, and of pass 1's accepted outcomes
        the one turning the hand least is kept.
        Pass 2, the rescue (only when pass 1 accepted none, and `smoothing_mesh_fallback` or
        `convergence_candidates` is on): every variant again with the smoothing's fallback to
        verification's certificate and the joint-space convergence of a rollout that stopped short;
        with `rescue_first_accepted` it stops like pass 1, else of its accepted outcomes the one
        turning the hand least is kept. An outcome of pass 2 or of a
        `fresh_plan` (a replan) that turns the hand more than `rescue_max_rotation_deg` is not kept.
        """
        c = self.config
        variants = self._variants(problem, waypoints, waypoints[-1])
        passes = (False, True) if c.smoothing_mesh_fallback or c.convergence_candidates > 0 else (False,)
        first = best = None
        for rescue in passes:
            for waypoints_i, posture, nullspace in variants:
                # only the direction's first outcome can be reported as a failure: later ones need
                # verification only as far as it decides them (_decisive_codes)
                complete = first is None and not fresh_plan
                out = self._follow_once(direction, problem, scene, waypoints_i, posture, plan_s, timings, deadline,
                                        nullspace, rescue, complete)
                first = first or out
                if rc.TIMEOUT in out.error_codes:
                    return best, first, True
                rot = out.metrics.get("ee_rotation_deg", np.inf) if out.accepted else np.inf
                if (rescue or fresh_plan) and rot > c.rescue_max_rotation_deg:
                    continue  # the rescue keeps no spin
                if out.accepted and (best is None or rot < best.metrics["ee_rotation_deg"]):
                    best = out
                if (best is not None and (not rescue or c.rescue_first_accepted)
                        and best.metrics["ee_rotation_deg"] <= c.rotation_retry_deg):
                    break
            if best is not None:
                break
        return best, first, False

    def _follow_once(self, direction, problem, scene: _Scene, waypoints, posture, plan_s, timings, deadline,
                     nullspace: bool = True, rescue: bool = False, complete: bool = True):
        """One rollout (given waypoints and posture configuration), smoothing and verification.

        With `rescue` (pass 2 of :meth:`_follow`), a rollout that stops short of the target (within
        the `convergence_*` reach) is finished by :meth:`_converge`'s certified straight joint
        segment to the IK solution nearest its end, and the smoothing may fall back to
        verification's certificate (:meth:`_smooth`). `complete`: a failure's codes and metrics
        must be complete (it may be reported); otherwise only whether it is accepted, and the
        accepted outcome itself, are exact (:meth:`_smooth_and_verify`).
        """
        c = self.config
        if time.perf_counter() >= deadline:
            return ExpertOutcome.failure(direction, rc.TIMEOUT, plan_time_s=plan_s)
        t = time.perf_counter()
        roll: FabricResult = scene.cached(
            ("rollout", _key(problem.start_config, waypoints, posture), nullspace),
            lambda: _frozen(scene.fabric.rollout(problem.start_config, waypoints, posture, posture_nullspace=nullspace,
                                                 finger_width=scene.finger_width)))
        timings.rollout.append(time.perf_counter() - t)
        timings.fabric_steps.append(roll.steps)
        timings.fabric_status.append(roll.status_name)
        timings.fabric_errors.append((roll.position_error, float(np.degrees(roll.rotation_error)), roll.min_clearance))
        codes = _rollout_codes(roll, c.verify)
        path = roll.path
        if rescue and roll.status not in (COLLISION, DIVERGED):
            # finish on the target itself (a miss, or a settle 5 mm off that leaves the goal volume)
            done = scene.cached(("converge", id(problem), id(roll), _key(waypoints[-1])),
                                lambda: _read_only(self._converge(scene, problem, roll, waypoints[-1])))
            path, codes = (path, codes) if done is None else (done, ())
        if codes:
            # the rollout did not reach the target (its last waypoint): no need to smooth and verify
            return ExpertOutcome.failure(direction, codes, plan_time_s=plan_s)
        return self._smooth_and_verify(direction, problem, scene, path, plan_s, timings, deadline, rescue, complete)

    def _smooth_and_verify(self, direction, problem, scene: _Scene, path, plan_s, timings, deadline,
                           fallback: bool = False, complete: bool = True):
        """Smoothing of the dense joint path (T, 7) to 50 steps and verification of the result.

        The smoother's check is the fabric's env spheres only: when the spline through few knots
        cuts a corner into a self (or mesh) collision, retry with twice the knots, closer to the path.
        """
        c = self.config

        def fail(codes, traj=None, metrics=None):
            return ExpertOutcome.failure(direction, codes, plan_time_s=plan_s, trajectory=traj, metrics=metrics)

        if time.perf_counter() >= deadline:
            return fail(rc.TIMEOUT)
        first = None
        points = c.smoothing_points
        for _ in range(1 + c.smoothing_refinements):
            t = time.perf_counter()
            smoothed = self._smooth(scene, problem, _knots(path, points), fallback)
            timings.smoothing.append(time.perf_counter() - t)
            traj = smoothed.trajectory
            if time.perf_counter() >= deadline:
                return fail(rc.TIMEOUT, traj)
            t = time.perf_counter()
            codes, min_clearance = self._verify_codes(scene, problem, traj, smoothed.valid, complete and first is None)
            reached = target_pose_for(problem, traj[-1], c.symmetric_grasp)
            metrics = trajectory_metrics(traj, reached, duration_s=smoothed.duration_s)
            metrics["min_clearance_m"] = min_clearance
            timings.verify.append(time.perf_counter() - t)
            if time.perf_counter() >= deadline:
                return fail(rc.TIMEOUT, traj, metrics)
            if not codes:
                return ExpertOutcome(direction, True, (), traj, plan_s, 0.0, metrics, target_pose=matrix_to_pose7(reached))
            first = first or fail(rc.sort_codes(codes), traj, metrics)
            if not set(codes) <= {rc.SELF_COLLISION, rc.ENV_COLLISION} or points >= path.shape[0]:
                break
            if not smoothed.valid and not fallback and c.smoothing_mesh_fallback and not c.refine_invalid_smoothing:
                break  # no free curve at all: left to the rescue pass (its mesh fallback)
            points *= 2
        return first

    def _verify_codes(self, scene: _Scene, problem, traj: np.ndarray, valid: bool, complete: bool):
        """(error codes, min clearance [m]) of the smoothed trajectory `traj` (50, 7): verification's
        report (experts.verify.verify_report), plus ``env_collision`` when the smoothing found no
        valid curve (`valid` False).

        Unless `complete`, only as much as decides the outcome and :meth:`_smooth_and_verify`'s
        choice to refine (the codes within {self_collision, env_collision} or not), cheapest first
        (:meth:`_decisive_codes`): an accepted trajectory gets every check, so what is kept is the same."""
        c = self.config
        key = ("verify", id(problem), _key(traj))
        if complete or key in scene.memo or not (c.verify.certify and c.verify.certify_self):
            report = scene.cached(key, lambda: verify_report(
                traj, problem, config=c.verify, ensemble=scene._ensemble, self_screen=scene.screen,
                ensemble_factory=lambda: scene.ensemble, symmetric_grasp=c.symmetric_grasp))
            codes = list(report.codes)
            if not valid and rc.ENV_COLLISION not in codes:
                codes.append(rc.ENV_COLLISION)
            return codes, report.min_clearance_m
        return scene.cached(("decisive", id(problem), _key(traj), bool(valid)),
                            lambda: self._decisive_codes(scene, problem, traj, valid))

    def _decisive_codes(self, scene: _Scene, problem, traj: np.ndarray, valid: bool):
        """:meth:`_verify_codes` without `complete`: the cheap checks (start, joint limits, goal
        pose, volume, jerk; any of them fails the trajectory and stops the refinement), then the
        environment certificate (``low_clearance`` stops the refinement, ``env_collision`` asks
        for it), then, only for a trajectory still free of every code, the self certificate. The
        checks and their thresholds are verification's own (experts.verify)."""
        from experts.verify import certified_env, certified_self, goal_codes, start_and_limit_codes

        c, v = self.config, self.config.verify
        env = [] if valid else [rc.ENV_COLLISION]
        cheap = start_and_limit_codes(traj, problem, v)
        cheap.extend(goal_codes(traj, problem, v, c.symmetric_grasp))
        if cheap:
            return list(rc.sort_codes(cheap + env)), float("nan")
        cert = certified_env(traj, problem.obstacles, margin_m=v.clearance_margin_m, spheres=scene.screen,
                             get_ensemble=lambda: scene.ensemble, max_depth=v.certify_max_depth)
        if cert.code is not None or env:
            codes = [] if cert.code is None else [cert.code]
            return list(rc.sort_codes(codes + [e for e in env if e not in codes])), cert.min_clearance_m
        code = certified_self(traj, scene.screen, lambda: scene.ensemble, max_depth=v.certify_max_depth)
        return ([] if code is None else [code]), cert.min_clearance_m

    def _converge(self, scene: _Scene, problem, roll: FabricResult, target: np.ndarray) -> np.ndarray | None:
        """The rollout's path (T, 7) extended by a straight joint segment from its last configuration
        to an IK solution of `target` (4, 4) (with `symmetric_grasp`, of either twin), or None.

        Only for a rollout that ended within `convergence_reach_m` / `convergence_reach_deg` of the
        target; the candidates are robot.ik.ranked_ik's solutions nearest the rollout's end (posture
        metric), at most `convergence_max_joint_rad` away in every joint, the first
        `convergence_candidates` tried in order; a segment is taken when it is free by the fabric's
        spheres at every `smoothing.collision_resolution_rad` step or, failing that, certified by
        verification's rule (:func:`_mesh_certify`). Smoothing and verification follow as for
        every rollout.
        """
        c = self.config
        if (c.convergence_candidates == 0 or roll.position_error > c.convergence_reach_m
                or np.degrees(roll.rotation_error) > c.convergence_reach_deg):
            return None
        end = roll.path[-1]
        poses = np.stack([target, flip(target)]) if c.symmetric_grasp else target[None]
        sols = _nearest_solutions(end, poses)
        sols = sols[np.abs(sols - end).max(axis=1) <= c.convergence_max_joint_rad][: c.convergence_candidates]
        mesh = _mesh_certify(scene, problem, c.verify, None)
        for q in sols:
            seg = interpolate_path(np.stack([end, q]), c.smoothing.collision_resolution_rad)
            if bool(np.all(_free(scene, seg))) or (bool(np.all(within_limits(seg))) and mesh(seg)):
                return np.concatenate([roll.path, seg[1:]])
        return None

    def _smooth(self, scene: _Scene, problem, knots: np.ndarray, fallback: bool = False):
        """smooth_path of `knots` (K, 7) with the fabric's spheres and the sphere certificate; when
        that finds no valid curve, `fallback` is asked and `smoothing_mesh_fallback` is on, once more with verification's
        own certificate (:func:`_mesh_certify`: spheres, then the meshes at the verification margin)
        and only the joint limits per configuration."""
        c = self.config
        ends = knots[[0, -1]]
        sphere_cert = scene.certify_fn(ends)
        smoothed = _own_copy(scene.cached(("smooth", _key(knots)), lambda: smooth_path(
            knots, is_valid=lambda q: _free(scene, q), config=c.smoothing, certify=sphere_cert)))
        if smoothed.valid or not (fallback and c.smoothing_mesh_fallback):
            return smoothed
        return _own_copy(scene.cached(("smooth_mesh", id(problem), _key(knots)), lambda: smooth_path(
            knots, is_valid=within_limits, config=c.smoothing, certify=_mesh_certify(scene, problem, c.verify, sphere_cert))))

    @staticmethod
    def _start_code(problem, scene: _Scene) -> str | None:
        start = np.asarray(problem.start_config, dtype=np.float64)
        if start.shape != (7,) or not np.all(np.isfinite(start)) or not _free(scene, start[None])[0]:
            return rc.START_INVALID
        return None

    def _goal_pose(self, problem) -> np.ndarray:
        """The pose the SE(3) plan goes to: the target T or, with `symmetric_grasp` and a goal
        without a configuration (a pose goal of `mpigen plan`), the twin of T (experts.grasp)
        nearer in rotation to the start's hand. A goal with a configuration (our scenes'
        candidates, whose twin the posture rule already chose) is planned to as it is: flipping
        those at solve time was measured worse (cubby / merged cubby / dresser, 36 Hybrid
        trajectories: 28 accepted with the flip by joint distance, 31 without; hand rotation
        164 / 152° vs 114 / 119° in cubby / merged cubby). Verification accepts either twin."""
        start = np.asarray(problem.start_config, dtype=np.float64)
        target = target_pose_for(problem, start)
        if (not self.config.symmetric_grasp or getattr(problem, "target_from_configs", False)
                or getattr(problem.goal, "config", None) is not None):
            return target
        return nearer_twin(target, eef_pose(start[None])[0, :3, :3])

    @staticmethod
    def _requested_pose(problem) -> np.ndarray:
        return target_pose_for(problem, np.asarray(problem.start_config, dtype=np.float64))

    # -- public API ------------------------------------------------------------------------------
    def solve(self, problem, rng: np.random.Generator | None = None, direction: str = "forward") -> ExpertOutcome:
        """Solve one planning problem (one direction).

        Args:
            problem: a PlanningProblem (start_config (7,), goal Candidate with the target pose, obstacles).
            rng: numpy Generator (or None); OMPL's seed is drawn from it (the fabric is deterministic).
            direction: the direction recorded in the outcome.
        """
        self.warmup()
        t0 = time.perf_counter()
        deadline = t0 + self.config.time_limit_s
        timings = StageTimings()
        scene = self._scene(problem.obstacles, finger_width_of(problem))
        timings.setup = time.perf_counter() - t0
        code = self._start_code(problem, scene)
        if code is not None:
            return ExpertOutcome.failure(direction, code, total_time_s=time.perf_counter() - t0)
        start_pose = eef_pose(np.asarray(problem.start_config, dtype=np.float64))
        waypoints, plan_s, hit = self.plan(scene, start_pose, self._goal_pose(problem), deadline, _seed_of(rng))
        timings.plan = plan_s
        if waypoints is None:
            code = rc.TIMEOUT if hit else rc.NO_PLAN
            return ExpertOutcome.failure(direction, code, plan_time_s=plan_s, total_time_s=time.perf_counter() - t0)
        return self._follow(direction, problem, scene, waypoints, plan_s, time.perf_counter() - t0, deadline, timings,
                            rng)

    def solve_pair(self, pair, rng: np.random.Generator | None = None) -> tuple[ExpertOutcome, ExpertOutcome]:
        """Forward and backward outcomes of a ProblemPair (one SE(3) plan, see the module docstring)."""
        forward, backward, _ = self.solve_pair_with_timings(pair, rng)
        return forward, backward

    def _reversed_plan(self, fwd, bwd, waypoints: np.ndarray, fwd_goal: np.ndarray) -> np.ndarray | None:
        """The backward direction's waypoints (N, 4, 4) from the forward plan reversed, or None (plan it
        on its own: `reuse_plan_backward` off, or the directions disagree on the twin)."""
        if not self.config.reuse_plan_backward:
            return None
        fwd_flipped = not np.allclose(fwd_goal, self._requested_pose(fwd))
        bwd_goal = self._goal_pose(bwd)
        if fwd_flipped != (not np.allclose(bwd_goal, self._requested_pose(bwd))):
            return None
        back_waypoints = waypoints[::-1].copy()
        if fwd_flipped:
            # both directions go to twins: the reversed path flipped starts at the backward start's
            # own hand pose and ends at the start pose's twin
            back_waypoints = flip(back_waypoints)
        back_waypoints[-1] = bwd_goal
        return back_waypoints

    def solve_pair_with_timings(self, pair, rng: np.random.Generator | None = None):
        """:meth:`solve_pair` plus the :class:`StageTimings` of the solve."""
        self.warmup()
        t0 = time.perf_counter()
        deadline = t0 + self.config.time_limit_s
        timings = StageTimings()
        fwd, bwd = pair.problem("forward"), pair.problem("backward")
        scene = self._scene(fwd.obstacles, finger_width_of(fwd))
        timings.setup = time.perf_counter() - t0
        codes = (self._start_code(fwd, scene), self._start_code(bwd, scene))
        if codes[0] is not None or codes[1] is not None:
            # forward's start is backward's goal: an invalid one is goal_invalid for the other direction
            f_code = codes[0] or rc.GOAL_INVALID
            b_code = codes[1] or rc.GOAL_INVALID
            half = (time.perf_counter() - t0) / 2
            return (
                ExpertOutcome.failure("forward", f_code, total_time_s=half),
                ExpertOutcome.failure("backward", b_code, total_time_s=half),
                timings,
            )
        start_pose = eef_pose(np.asarray(fwd.start_config, dtype=np.float64))
        fwd_goal = self._goal_pose(fwd)
        waypoints, plan_s, hit = self.plan(scene, start_pose, fwd_goal, deadline, _seed_of(rng))
        timings.plan = plan_s
        if waypoints is None:
            code = rc.TIMEOUT if hit else rc.NO_PLAN
            half = (time.perf_counter() - t0) / 2
            return (
                ExpertOutcome.failure("forward", code, plan_time_s=plan_s, total_time_s=half),
                ExpertOutcome.failure("backward", code, plan_time_s=plan_s, total_time_s=half),
                timings,
            )
        back_waypoints = self._reversed_plan(fwd, bwd, waypoints, fwd_goal)
        shared = (time.perf_counter() - t0) / 2
        out_f = self._follow("forward", fwd, scene, waypoints, plan_s, shared, deadline, timings, rng)
        if back_waypoints is None:
            t1 = time.perf_counter()
            start_pose = eef_pose(np.asarray(bwd.start_config, dtype=np.float64))
            back_waypoints, plan_b, hit = self.plan(scene, start_pose, self._goal_pose(bwd), deadline, _seed_of(rng))
            timings.plan += plan_b
            if back_waypoints is None:
                code = rc.TIMEOUT if hit else rc.NO_PLAN
                out_b = ExpertOutcome.failure(
                    "backward", code, plan_time_s=plan_b, total_time_s=shared + time.perf_counter() - t1
                )
                return out_f, out_b, timings
            shared_b = shared + time.perf_counter() - t1
        else:
            shared_b = shared
        out_b = self._follow("backward", bwd, scene, back_waypoints, plan_s, shared_b, deadline, timings, rng)
        return out_f, out_b, timings
