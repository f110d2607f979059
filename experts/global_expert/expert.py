"""The Global expert: collision-free IK → AIT* in joint space → shortcutting → collision-aware
cubic spline under the velocity/acceleration limits → 50 steps evenly in time → full verification.

Stages and where their time goes are described in docs/experts.md. Every solve runs under the hard
wall-clock limit ``time_limit_s``: the planner's termination condition never passes it, and the
stages after the planner check it before they start; a solve past it is recorded as ``timeout``.
A C++ call that does not return cannot be interrupted from inside the process: datagen's task-level
watchdog covers that case.

``solve_pair`` plans once (forward start → forward goal configuration) and produces both
directions from that plan: the forward path and the reversed path are shortcut (randomised) and
smoothed separately and each is verified against its own problem, as the reference does. When the plan
ends at a near goal (another IK solution of the goal pose, nearest the start) instead of the pair's
goal configuration (the backward start), a free straight joint-space segment from the backward start
to that end is prepended to the reversed path (``bridge_backward``) when it is short (at most
``bridge_max_joint_rad`` on any joint and ``bridge_max_rotation_deg`` of hand rotation: a straight
joint segment between two IK solutions of one pose can spin the hand in place); only when that
segment is not free or too long, or the reversed path fails smoothing/verification, or the forward
plan failed (``backward_after_no_plan``), is the backward direction planned on its own. When
one direction ends accepted and the other failed (not by timeout), the failed one is made from the
accepted trajectory reversed in time (``reverse_sibling``, :meth:`GlobalExpert._from_sibling`).

No path: the search runs again with a fresh seed, up to ``plan_attempts`` in all (later attempts
never retreat first). Spins: an accepted trajectory turning the hand more than ``spin_replan_deg``
is planned again to the IK solutions that turn it least (:meth:`GlobalExpert._despin`,
robot.winding).

Posture rule and symmetric grasps: pose goals get the collision-free IK solutions nearest the start
in the weighted joint metric of :func:`robot.ik.posture_distance` over an even q7 sweep, of the
target and (``symmetric_grasp``) of its twin T·Rz(π) (experts.grasp); verification judges the final
pose against the nearer twin, and the outcome's ``target_pose`` is that twin. (Keeping only bridgeable near goals before planning was measured worse: dresser 97.5 -> 90 %
success, EE paths 68 -> 106 cm on tabletop.) A start or
goal with sphere clearance below ``retreat_first_clearance_m`` goes to the retreat fallback at once.

Timing fields: ``plan_time_s`` is the planner's wall time (the same for both outcomes of a pair);
``total_time_s`` is each outcome's share of the work: half of the shared part (checker setup, IK,
planning) plus its own shortcutting, smoothing and verification, so the sum over the rows of an
index is the compute spent.
"""

from __future__ import annotations

import dataclasses
import importlib
import time

import numpy as np

from experts import result as rc
from experts.global_expert.config import PLANNING_CHECKERS, GlobalExpertConfig
from experts.global_expert.ompl_joint import JointPlanner, PlanResult, segment_configs
from experts.global_expert.retreat import retreat_path
from experts.metrics import hand_rotation_deg, max_jerk, trajectory_metrics
from experts.result import ExpertOutcome
from experts.smoothing import interpolate_path, smooth_path
from experts.grasp import twins
from experts.verify import (finger_width_of, goal_configs_of, limit_bounds, target_pose_for, verify_report,
                            within_limits)
from robot.ik import ranked_ik
from robot.kinematics import eef_pose
from robot.winding import line_hand_rotation, min_hand_rotation
from robot.transforms import matrix_to_pose7
from robot.collision.scene_checks import SceneCheckers
from robot.constants import FINGER_WIDTH

#: Verification codes the certified retry (GlobalExpertConfig.certify_retry) answers.
_CLEARANCE_CODES = frozenset((rc.ENV_COLLISION, rc.LOW_CLEARANCE))


def _hand_rotation_deg(traj: np.ndarray) -> float:
    """Hand rotation travelled along a trajectory (N, 7) [deg]: the sum of the geodesic angles
    between successive `right_gripper` rotations."""
    return hand_rotation_deg(eef_pose(np.asarray(traj, dtype=np.float64))[:, :3, :3])


class _Scene:
    """Checkers for one obstacle set, shared by the directions of a pair: the planning checker and
    the verification's screen and mesh ensemble come from one
    :class:`~robot.collision.scene_checks.SceneCheckers` (``checks``), each built once."""

    #: Mesh clearance [m] the planning checker demands of configurations where only finger spheres
    #: touch (off the paper's opening, ``mesh_fingers``), tapered to 0 within 0.2 rad of a solve's
    #: start and goals. The planner and the smoothing check configurations 3° apart, over which a
    #: finger pad moves centimetres: with 2 mm (the SphereChecker default) 16 of 197 open-finger
    #: problems clipped a finger between checks (env_collision / low_clearance, bench/plan.py);
    #: 10 mm is about the cushion the finger spheres give at 0.025 (up to 11 mm beyond the hulls).
    #: Endpoints (strictly_valid: the start, goal configurations, IK goals) need only the 2 mm of
    #: ``checks.spheres``; within ENDPOINT_RADIUS_RAD of one accepted in the solve, the clearance
    #: tapers to 0 as it does at the given start and goals.
    FINGER_CLEARANCE_M = 0.01
    ENDPOINT_RADIUS_RAD = 0.2

    def __init__(self, checks: SceneCheckers, checker) -> None:
        self.checks = checks
        self.checker = checker
        self.certifier = None
        self._ends = np.zeros((0, 7))  # endpoints accepted by strictly_valid in this solve (open fingers)

    def begin_solve(self) -> None:
        """Forget the endpoints of the previous solve (each solve registers its own)."""
        self._ends = np.zeros((0, 7))

    def _ends_checker(self):
        """The planning checker's twin whose clearance tapers at this solve's accepted endpoints."""
        return self.checks.get("planning:endpoints", lambda: type(self.checker)(
            self.obstacles, finger_width=self.finger_width, mesh_fingers=True,
            mesh_fingers_clearance_m=self.FINGER_CLEARANCE_M, ensemble_factory=lambda: self.checks.ensemble))

    def _add_ends(self, q: np.ndarray) -> None:
        """Register accepted endpoints (K, 7): the clearance tapers at them too."""
        self._ends = np.vstack([self._ends, q])
        self._ends_checker().taper_clearance_near(self._ends, self.ENDPOINT_RADIUS_RAD)

    def _near_end_rescue(self, q: np.ndarray, ok: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """Open fingers: rows of q (B, 7) refused by the planning checker but within limits and
        ENDPOINT_RADIUS_RAD (max joint difference) of an accepted endpoint are judged with the
        clearance tapered at those endpoints instead; `ok` updated in place."""
        if not self._ends.shape[0]:
            return ok
        cand = limits & ~ok
        if cand.any():
            idx = np.flatnonzero(cand)
            near = np.abs(q[idx, None, :] - self._ends[None]).max(axis=2).min(axis=1) <= self.ENDPOINT_RADIUS_RAD
            idx = idx[near]
            if idx.size:
                ok[idx] = ~np.asarray(self._ends_checker().in_collision(q[idx]), dtype=bool)
        return ok

    @property
    def obstacles(self):
        return self.checks.obstacles

    @property
    def finger_width(self) -> float:
        return self.checks.finger_width

    @property
    def ensemble(self):
        """The mesh ensemble if it was built, else None (verification builds it on need)."""
        return self.checks.peek("ensemble")

    def get_screen(self):
        """The verification screen (experts.verify.self_screen_checker's checker), built once per scene."""
        return self.checks.screen

    def is_valid(self, q: np.ndarray) -> np.ndarray:
        """Within limits and free by the planning checker (open fingers: or near an accepted
        endpoint and free by ``checks.spheres``), bool (B,)."""
        q = np.atleast_2d(q)
        if not self.checker.mesh_fingers:  # one fused kernel: limits + sphere FK + self/env tests
            return self.checker.free(q, *limit_bounds())
        limits = within_limits(q)
        ok = limits.copy()
        if ok.any():
            ok[ok] = ~np.asarray(self.checker.in_collision(q[ok]), dtype=bool)
        return self._near_end_rescue(q, ok, limits)

    def get_ensemble(self):
        return self.checks.ensemble

    def edge_check(self):
        """The planners' edge test agreeing with :meth:`is_valid` ((N, 7), in_order -> index of an
        invalid row or -1; the fused kernel of SphereChecker.first_invalid), or None with open
        fingers (is_valid then has its endpoint rescue)."""
        if self.checker.mesh_fingers:
            return None
        low, high = limit_bounds()
        return lambda q, in_order: self.checker.first_invalid(q, low, high, in_order)

    def strictly_valid(self, q: np.ndarray, register: bool = True) -> np.ndarray:
        """Within limits, free by the planning checker (open fingers: or by ``checks.spheres``, 2 mm
        at finger contacts) and by the mesh ensemble ("any"); accepted rows become this solve's
        endpoints (open fingers, see _near_end_rescue) unless `register` is False.

        The mesh env check is implied by the sphere check (the spheres contain the link hulls); the
        mesh self check runs only where the self screen (mesh checkers' link pairs) flags a
        configuration, so the ensemble is built only when needed.
        """
        q = np.atleast_2d(q)
        ok = self.is_valid(q)
        if self.checker.mesh_fingers:  # an endpoint needs the 2 mm of checks.spheres, not the planner's clearance
            limits = within_limits(q)
            cand = limits & ~ok
            if cand.any():
                ok[cand] = ~np.asarray(self.checks.spheres.in_collision(q[cand]), dtype=bool)
        if ok.any():
            idx = np.flatnonzero(ok)
            flagged = np.asarray(self.get_screen().self_collision(q[idx]), dtype=bool)
            if flagged.any():
                sub = q[idx[flagged]]
                ens = self.get_ensemble()
                bad = np.asarray(ens.env_collision(sub, mode="any"), dtype=bool) | np.asarray(ens.self_collision(sub), dtype=bool)
                ok[idx[flagged][bad]] = False
        if register and self.checker.mesh_fingers and ok.any():
            self._add_ends(q[ok])
        return ok


#: Candidates checked at a time while looking for the least-turning free one (_free_within_slack).
SLACK_SCAN_BLOCK = 8


def _free_within_slack(cand: np.ndarray, rot: np.ndarray, valid, slack: float) -> tuple[np.ndarray, np.ndarray]:
    """The free rows of `cand` (K, 7) whose `rot` (K,) is within `slack` of the least `rot` among
    the free rows, in `cand`'s order, with their `rot`; `valid` ((n, 7) -> (n,) bool) is asked
    only what the answer needs: candidates in order of `rot`, SLACK_SCAN_BLOCK at a time, until a
    free one sets the least, then the unchecked rest within `slack` of it in one call.

    The same rows as checking every candidate (`valid` is per row) and keeping the free ones with
    rot ≤ min(rot[free]) + slack; the spin rule's goals (`_despin_goals`) check ≈ half of their
    200 candidates this way on the cubby problems of bench/experts.py.
    """
    n = cand.shape[0]
    ok = np.zeros(n, dtype=bool)
    checked = np.zeros(n, dtype=bool)
    order = np.argsort(rot, kind="stable")
    least = None
    for lo in range(0, n, SLACK_SCAN_BLOCK):
        block = order[lo:lo + SLACK_SCAN_BLOCK]
        ok[block], checked[block] = valid(cand[block]), True
        if ok[block].any():
            least = float(rot[block][ok[block]].min())
            break
    if least is None:
        return cand[:0], rot[:0]
    window = rot <= least + slack
    rest = np.flatnonzero(window & ~checked)
    if rest.size:
        ok[rest] = valid(cand[rest])
    keep = ok & window
    return cand[keep], rot[keep]


class GlobalExpert:
    """The Global expert (registered as ``global``).

    Args:
        config: :class:`GlobalExpertConfig` (defaults when None).
    """

    name = "global"

    def __init__(self, config: GlobalExpertConfig | None = None) -> None:
        self.config = config or GlobalExpertConfig()
        self._last_scene: _Scene | None = None

    def warmup(self) -> None:
        """Import OMPL and the retiming's libraries (toppra, scipy.interpolate: ≈ 0.3 CPU-s), so the
        first solve's clock (its `total_time_s`, its time budget) does not pay for them."""
        from ompl import base, geometric, util  # noqa: F401

        from experts.smoothing import warm_up

        warm_up()

    # -- helpers ---------------------------------------------------------------------------------
    def _scene(self, obstacles, finger_width: float = FINGER_WIDTH, checks: SceneCheckers | None = None) -> _Scene:
        """Checkers for `obstacles`, reused while the same object comes back (the pairs of one scene
        share their Obstacles): the mesh ensemble is built once per scene, not per pair. `checks`: a
        SceneCheckers already built for this scene (datagen's solver hands the candidates' one, so
        their sphere model and ensemble are not built again); used only if it serves the request."""
        last = self._last_scene
        if last is not None and last.checks.serves(obstacles, finger_width):
            last.begin_solve()
            return last
        if checks is None or not checks.serves(obstacles, finger_width):
            checks = SceneCheckers(obstacles, finger_width)
        module, cls = PLANNING_CHECKERS[self.config.checker].split(":")
        # at another opening than the paper's, finger-only sphere contacts go to the meshes (open
        # grasps sit a few mm from the object; robot.collision.spheres) with _Scene.FINGER_CLEARANCE_M
        # of clearance away from the ends; the default path is unchanged
        opened = checks.finger_width != FINGER_WIDTH
        kw = ({"mesh_fingers": True, "mesh_fingers_clearance_m": _Scene.FINGER_CLEARANCE_M,
               "ensemble_factory": lambda: checks.ensemble} if opened else {"mesh_fingers": False})
        checker = checks.get(f"planning:{self.config.checker}", lambda: getattr(importlib.import_module(module), cls)(
            obstacles, finger_width=checks.finger_width, **kw))
        self._last_scene = _Scene(checks, checker)
        return self._last_scene

    def _planner(self, scene: _Scene, certify: bool | None = None) -> JointPlanner:
        """The scene's AIT* planner; its edges certified with `certify` (None: `certify_edges`)."""
        c = self.config
        certify = c.certify_edges if certify is None else certify
        return JointPlanner(
            scene.is_valid,
            resolution_rad=c.collision_resolution_rad,
            bound_margin_rad=c.bound_margin_rad,
            batch_size=c.batch_size,
            rewire_factor=c.rewire_factor,
            edge_certifier=self._certifier(scene) if certify else None,
            edge_check=scene.edge_check(),
        )

    def _certifier(self, scene: _Scene):
        """The scene's SphereCertifier at the planning margin (built on first use)."""
        c = self.config
        if scene.certifier is None:
            from robot.collision.certify import SphereCertifier

            margin = c.verify.clearance_margin_m if c.planning_margin_m is None else c.planning_margin_m
            scene.certifier = SphereCertifier(scene.checker, margin)
        return scene.certifier

    def _smooth(self, path: np.ndarray, scene: _Scene, certify: bool | None = None):
        """smooth_path with the scene's checks; certified with `certify` (None: `certify_smoothing`)."""
        certify = self.config.certify_smoothing if certify is None else certify
        cert = self._certifier(scene) if certify else None
        return smooth_path(path, is_valid=scene.is_valid, config=self.config.smoothing,
                           certify=None if cert is None else cert.with_ends(path[[0, -1]]))

    def _near_ik(self, pose: np.ndarray, start: np.ndarray, scene: _Scene, count: int,
                 exclude: np.ndarray | None = None) -> np.ndarray:
        """Up to `count` collision-free IK solutions (K, 7) of a `right_gripper` pose, nearest to `start`.

        The posture rule (docs/experts.md): every branch of the closed-form IK over `ik_q7_samples`
        evenly spaced q7 values (plus the start's own q7), of the pose and, with `symmetric_grasp`,
        of its twin T·Rz(π), is ranked by :func:`robot.ik.posture_distance` to `start` and checked
        in that order (sphere checker, then the mesh ensemble), at most `ik_retries` of them;
        solutions closer than 0.2 rad (max joint difference) to one already kept or to an `exclude`
        row are skipped. Deterministic: no random draws.
        """
        c = self.config
        if count <= 0:
            return np.zeros((0, 7))
        cand, _ = ranked_ik(twins(pose, c.symmetric_grasp), start, q7_samples=c.ik_q7_samples)
        found: list[np.ndarray] = []
        if cand.shape[0] == 0:
            return np.zeros((0, 7))
        others = [] if exclude is None else list(np.asarray(exclude).reshape(-1, 7))
        chunk = 16
        for i in range(0, min(cand.shape[0], c.ik_retries), chunk):
            block = cand[i:min(i + chunk, c.ik_retries)]
            block = block[scene.strictly_valid(block)]
            for q in block:
                if all(np.abs(q - f).max() > 0.2 for f in found + others):
                    found.append(q)
                if len(found) >= count:
                    return np.array(found)
        return np.array(found).reshape(-1, 7)

    def _ik_goals(self, pose: np.ndarray, scene: _Scene, rng: np.random.Generator, start: np.ndarray) -> np.ndarray:
        """Up to `ik_goals` collision-free IK solutions (K, 7) of a pose goal, nearest to the start."""
        del rng  # the search is deterministic (nearest branches first)
        return self._near_ik(pose, start, scene, self.config.ik_goals)

    @staticmethod
    def _pose_goal_open(problem) -> bool:
        """The goal is a pose (any IK solution may end the path), not an exact configuration."""
        if getattr(problem, "exact_goal_config", False) or getattr(problem, "target_from_configs", False):
            return False
        return getattr(problem.goal, "pose", None) is not None

    def _with_near_goals(self, problem, configs: np.ndarray, scene: _Scene, start: np.ndarray) -> np.ndarray:
        """`configs` plus up to `near_goals` IK solutions of the target pose nearest the start."""
        if self.config.near_goals <= 0 or not self._pose_goal_open(problem):
            return configs
        extra = self._near_ik(problem.goal.pose, start, scene, self.config.near_goals, exclude=configs)
        return np.vstack([configs, extra]) if extra.shape[0] else configs

    def _bridge_free(self, a: np.ndarray, b: np.ndarray, scene: _Scene) -> bool:
        """The straight joint-space segment a→b is short and free: max |Δq_j| ≤ `bridge_max_joint_rad`,
        hand rotation along it (FK at the planner's resolution) ≤ `bridge_max_rotation_deg`, and
        every configuration valid (limits + planning checker)."""
        c = self.config
        if np.abs(b - a).max() > c.bridge_max_joint_rad:
            return False
        seg = segment_configs(a, b, c.collision_resolution_rad)
        rot = eef_pose(np.vstack([a[None], seg]))[:, :3, :3]
        if hand_rotation_deg(rot) > c.bridge_max_rotation_deg:
            return False
        return bool(np.all(scene.is_valid(seg)))

    def _seed(self, rng: np.random.Generator) -> int:
        return int(rng.integers(1, 2**31 - 1))

    def _goals(self, problem, scene: _Scene, rng) -> tuple[np.ndarray | None, str | None]:
        """Goal configurations, or (None, code) for goal_invalid / no_ik."""
        start = np.asarray(problem.start_config, dtype=np.float64)
        configs = goal_configs_of(problem)
        if configs.shape[0]:
            configs = configs[scene.strictly_valid(configs)]
            if not configs.shape[0]:
                return None, rc.GOAL_INVALID
            return self._with_near_goals(problem, configs, scene, start), None
        pose = getattr(problem.goal, "pose", None)
        if pose is None:
            return None, rc.GOAL_INVALID
        goals = self._ik_goals(pose, scene, rng, start)
        return (goals, None) if goals.shape[0] else (None, rc.NO_IK)

    def _finish(self, direction, raw_path, problem, scene, plan: PlanResult, shared_s, deadline, rng) -> ExpertOutcome:
        """Shortcut, smooth, verify one direction of a plan."""
        c = self.config
        t0 = time.perf_counter()

        def fail(code, traj=None, metrics=None):
            return ExpertOutcome.failure(
                direction, code, plan_time_s=plan.time_s, total_time_s=shared_s + time.perf_counter() - t0,
                trajectory=traj, metrics=metrics,
            )

        if time.perf_counter() >= deadline:
            return fail(rc.TIMEOUT)
        smoothed = self._shortcut_and_smooth(raw_path, scene, rng, deadline)
        if smoothed is None:
            return fail(rc.TIMEOUT)
        report = self._verify(smoothed.trajectory, problem, scene)
        if c.certify_retry and set(report.codes) & _CLEARANCE_CODES and time.perf_counter() < deadline:
            retried = self._certified_retry(raw_path, scene, rng, deadline)
            if retried is not None:
                smoothed, report = retried, self._verify(retried.trajectory, problem, scene)
        if not report.codes and c.spin_replan_deg < 360 and time.perf_counter() < deadline:
            smoothed, report = self._despin(raw_path[0], problem, scene, rng, deadline, smoothed, report)
        out = self._outcome(direction, smoothed.trajectory, smoothed.duration_s, report, problem,
                            plan.time_s, shared_s + time.perf_counter() - t0)
        if time.perf_counter() >= deadline:
            return fail(rc.TIMEOUT, out.trajectory, out.metrics)
        return out

    def _outcome(self, direction, traj, duration_s, report, problem, plan_time_s, total_time_s) -> ExpertOutcome:
        """The outcome of a verified trajectory: accepted when `report` has no codes, with the
        index metrics and the twin of the target it reached."""
        reached = target_pose_for(problem, traj[-1], self.config.symmetric_grasp)
        metrics = trajectory_metrics(traj, reached, duration_s=duration_s)
        metrics["min_clearance_m"] = report.min_clearance_m
        if report.codes:
            return ExpertOutcome.failure(direction, report.codes, plan_time_s=plan_time_s, total_time_s=total_time_s,
                                         trajectory=traj, metrics=metrics)
        return ExpertOutcome(direction, True, (), traj, plan_time_s, total_time_s, metrics,
                             target_pose=matrix_to_pose7(reached))

    def _from_sibling(self, accepted: ExpertOutcome, problem, failed: ExpertOutcome, scene: _Scene, rng) -> ExpertOutcome:
        """The reverse-sibling rule (``reverse_sibling``): a pair's failed direction made from its
        accepted sibling's trajectory reversed in time, verified against the failed direction's own
        problem; `failed` is returned when that does not give an accepted outcome.

        The reversed trajectory is used as it is when it begins at the problem's start (a
        velocity-, acceleration- and jerk-bounded trajectory reversed in time keeps those bounds;
        its configurations are the sibling's, already verified free); when it begins at another IK
        solution of the start pose, a short free bridge (:meth:`_bridge_free`) joins the start to
        it and the whole is shortcut and smoothed again. The rescue gets what is left of the failed
        direction's own `time_limit_s`; its time is added to the failed direction's.
        """
        t0 = time.perf_counter()
        budget = self.config.time_limit_s - failed.total_time_s
        if budget <= 0 or accepted.trajectory is None:
            return failed
        deadline = t0 + budget
        start = np.asarray(problem.start_config, dtype=np.float64)
        reverse = np.asarray(accepted.trajectory, dtype=np.float64)[::-1].copy()
        duration = accepted.metrics.get("duration_s", float("nan"))
        if np.abs(reverse[0] - start).max() > 1e-6:
            if not self._bridge_free(start, reverse[0], scene):
                return failed
            smoothed = self._shortcut_and_smooth(np.vstack([start[None], reverse]), scene, rng, deadline)
            if smoothed is None:
                return failed
            reverse, duration = smoothed.trajectory, smoothed.duration_s
        report = self._verify(reverse, problem, scene)
        spent = failed.total_time_s + time.perf_counter() - t0
        if report.codes or time.perf_counter() >= deadline:
            return dataclasses.replace(failed, total_time_s=spent)
        return self._outcome(failed.direction, reverse, duration, report, problem, failed.plan_time_s, spent)

    def _despin_goals(self, pose: np.ndarray, start: np.ndarray, scene: _Scene, measure) -> np.ndarray:
        """Up to `ik_goals` free IK solutions (K, 7) of `pose` (and its twin) that turn the hand least
        on the way from `start` by `measure` ((7,), (K, 7) -> (K,) [rad]: robot.winding's
        min_hand_rotation or line_hand_rotation): within `goal_rotation_slack_deg` of the least among
        the free solutions, nearest the start (posture rule) first, 0.2 rad apart."""
        c = self.config
        cand, _ = ranked_ik(twins(pose, c.symmetric_grasp), start, q7_samples=c.ik_q7_samples)
        cand = cand[:c.ik_retries]
        free, rot = _free_within_slack(cand, measure(start, cand) if cand.shape[0] else np.zeros(0),
                                       lambda q: scene.strictly_valid(q, register=False),
                                       np.radians(c.goal_rotation_slack_deg))
        if free.shape[0] == 0:
            return free
        found: list[np.ndarray] = []
        for q in free:
            if all(np.abs(q - f).max() > 0.2 for f in found):
                found.append(q)
            if len(found) >= c.ik_goals:
                break
        goals = np.array(found)
        if scene.checker.mesh_fingers:
            scene.strictly_valid(goals)  # registered as endpoints (open fingers)
        return goals

    def _despin(self, start: np.ndarray, problem, scene: _Scene, rng, deadline, smoothed, report):
        """The spin rule: an accepted trajectory turning the hand more than `spin_replan_deg` is
        planned again (AIT*, shortcut, smoothing, verification), once to the goals that wind the
        hand the short way (robot.winding.min_hand_rotation) and once to those whose straight
        joint segment turns it least (line_hand_rotation), both by :meth:`_despin_goals`; the
        accepted trajectory that turns the hand least is kept. Pose goals only (configuration goals
        stay exact). Returns (smoothed, report)."""
        c = self.config
        if not self._pose_goal_open(problem):
            return smoothed, report
        best = _hand_rotation_deg(smoothed.trajectory)
        for measure in (min_hand_rotation, line_hand_rotation):
            if best <= c.spin_replan_deg or time.perf_counter() >= deadline:
                break
            goals = self._despin_goals(problem.goal.pose, start, scene, measure)
            plan = (self._plan(start, goals, scene, rng, deadline, attempts=1, share=c.retry_budget_share)
                    if goals.shape[0] else None)
            if plan is None or plan.path is None or time.perf_counter() >= deadline:
                continue
            other = self._shortcut_and_smooth(plan.path, scene, rng, deadline)
            if other is None or _hand_rotation_deg(other.trajectory) >= best:
                continue
            other_report = self._verify(other.trajectory, problem, scene)
            if not other_report.codes:
                smoothed, report, best = other, other_report, _hand_rotation_deg(other.trajectory)
        return smoothed, report

    def _verify(self, traj: np.ndarray, problem, scene: _Scene):
        c = self.config
        return verify_report(traj, problem, config=c.verify, ensemble=scene.ensemble, spheres=scene.checker,
                             self_screen=scene.get_screen(), ensemble_factory=scene.get_ensemble,
                             symmetric_grasp=c.symmetric_grasp)

    def _certified_retry(self, raw_path: np.ndarray, scene: _Scene, rng, deadline):
        """The planner rule (docs/verification.md §2.3) for a trajectory verification rejected for
        env_collision or low_clearance: when the raw path (its 3° polyline) is certified at the
        planning margin (SphereCertifier, capped at its ends), shortcut and smooth it again with
        certified shortcut edges and smoothing checks; else plan again between its ends with
        certified AIT* edges first. Returns the new SmoothedPath, or None (no plan, or past the
        deadline)."""
        c = self.config
        cert = self._certifier(scene).with_ends(raw_path[[0, -1]])
        if not cert(interpolate_path(raw_path, c.collision_resolution_rad)):
            plan = self._plan(raw_path[0], raw_path[-1:], scene, rng, deadline, certify=True, share=c.retry_budget_share)
            if plan.path is None:
                return None
            raw_path = plan.path
        return self._shortcut_and_smooth(raw_path, scene, rng, deadline, certify=True)

    def _shortcut_and_smooth(self, raw_path, scene: _Scene, rng, deadline, certify: bool | None = None):
        """Shortcut (randomised) and smooth; retried with fresh shortcuts while the jerk is too high.

        `certify` (None: the config's certify_edges / certify_smoothing) certifies the shortcut
        edges and the smoothing's checks. Returns the smoothed path with the lowest max jerk among
        the valid attempts (or the last attempt when none was valid), or None past the deadline.
        """
        c = self.config
        best = None
        for _ in range(c.smoothing_attempts):
            path = raw_path
            if c.shortcut_rounds:
                path = self._planner(scene, certify).shortcut(raw_path, seed=self._seed(rng), rounds=c.shortcut_rounds,
                                                              interpolate_to=c.shortcut_interpolate)
            if time.perf_counter() >= deadline:
                return None
            smoothed = self._smooth(path, scene, certify)
            jerk = max_jerk(smoothed.trajectory)
            if best is None or (smoothed.valid, -jerk) > (best[0].valid, -best[1]):
                best = (smoothed, jerk)
            if smoothed.valid and jerk <= c.verify.jerk_threshold_rad:
                break
            if time.perf_counter() >= deadline:
                return None
        return best[0]

    def _start_code(self, problem, scene: _Scene) -> str | None:
        start = np.asarray(problem.start_config, dtype=np.float64)
        if start.shape != (7,) or not np.all(np.isfinite(start)) or not scene.strictly_valid(start[None])[0]:
            return rc.START_INVALID
        return None

    # -- public API ------------------------------------------------------------------------------
    def solve(self, problem, rng: np.random.Generator, direction: str = "forward") -> ExpertOutcome:
        """Solve one planning problem (one direction).

        Args:
            problem: a PlanningProblem (start_config (7,), goal Candidate, obstacles, goal_configs).
            rng: numpy Generator; IK draws and the OMPL seeds come from it.
            direction: the direction recorded in the outcome.
        """
        t0 = time.perf_counter()
        deadline = t0 + self.config.time_limit_s
        scene = self._scene(problem.obstacles, finger_width_of(problem))
        if scene.checker.mesh_fingers:  # open grasps may sit < 2 mm from their object (robot.collision.spheres)
            scene.checker.taper_clearance_near(np.vstack([np.reshape(problem.start_config, (1, 7)), goal_configs_of(problem)]),
                                                _Scene.ENDPOINT_RADIUS_RAD)
        code = self._start_code(problem, scene)
        goals = None
        if code is None:
            goals, code = self._goals(problem, scene, rng)
        if code is not None:
            return ExpertOutcome.failure(direction, code, total_time_s=time.perf_counter() - t0)
        plan = self._plan(problem.start_config, goals, scene, rng, deadline)
        if plan.path is None:
            code = rc.TIMEOUT if plan.hit_deadline else rc.NO_PLAN
            return ExpertOutcome.failure(direction, code, plan_time_s=plan.time_s, total_time_s=time.perf_counter() - t0)
        return self._finish(direction, plan.path, problem, scene, plan, time.perf_counter() - t0, deadline, rng)

    def _plan(self, start, goals, scene, rng, deadline, certify: bool | None = None,
              attempts: int | None = None, share: float = 1.0) -> PlanResult:
        """:meth:`_plan_once`, again with a fresh seed (up to `attempts`, None: `plan_attempts`, in
        all) while it finds no path before the deadline; later attempts never retreat first (the
        plain attempt, then the retreat fallback). Time and iterations are summed over the attempts.
        `share`: of the plan budget, per attempt (`retry_budget_share` for the second chances)."""
        plan = self._plan_once(start, goals, scene, rng, deadline, certify, share=share)
        for _ in range((self.config.plan_attempts if attempts is None else attempts) - 1):
            if plan.path is not None or plan.hit_deadline or time.perf_counter() >= deadline:
                break
            again = self._plan_once(start, goals, scene, rng, deadline, certify, retreat_first=False, share=share)
            plan = dataclasses.replace(again, time_s=plan.time_s + again.time_s,
                                       iterations=plan.iterations + again.iterations)
        return plan

    def _plan_once(self, start, goals, scene, rng, deadline, certify: bool | None = None,
                   retreat_first: bool = True, share: float = 1.0) -> PlanResult:
        """AIT* from start to any goal; on no solution after `retreat_after_s`, the retreat fallback.

        Fallback (start or goals with little clearance, deep in a pocket or drawer): the hand backs
        out along its approach axis (:func:`experts.global_expert.retreat.retreat_path`) from the start
        and from every goal; AIT* then plans between the retreat ends with the rest of the budget and
        the retreat segments are joined to its path. `certify`: AIT* edges certified (None:
        `certify_edges`). `share`: the budget is this share of `max_iterations` (time mode:
        `planner_budget_s`), the plain attempt's give-up point staying where it is.
        """
        c = self.config
        t0 = time.perf_counter()
        start = np.asarray(start, dtype=np.float64)
        by_iterations = c.termination == "iterations"  # budgets in AIT* termination checks, else seconds
        budget = c.max_iterations if by_iterations else c.planner_budget_s
        if share < 1.0:
            budget = max(1, int(round(budget * share))) if by_iterations else budget * share
        after = c.retreat_after_iterations if by_iterations else c.retreat_after_s
        give_up = after if c.retreat and after < budget else None
        if give_up and retreat_first and c.retreat_first_clearance_m > 0:
            # a start or goal deep in a pocket (clearance below the threshold): retreat first instead of
            # spending `after` on a plain attempt that rarely finds the narrow way out
            ends = np.vstack([start[None], np.asarray(goals, dtype=np.float64).reshape(-1, 7)])
            if float(np.min(scene.checker.min_distance(ends))) < c.retreat_first_clearance_m:
                give_up = 0
        if give_up == 0:  # retreat first
            plan = PlanResult(None, 0.0, np.inf, np.inf, 0, False)
        else:
            plan = self._run_planner(scene, start, goals, budget, rng, deadline, give_up_s=give_up, certify=certify)
        if plan.path is not None or plan.hit_deadline or give_up is None:
            return plan
        first = plan.time_s
        kw = dict(clearance_m=c.retreat_clearance_m, max_distance_m=c.retreat_distance_m,
                  resolution_rad=c.collision_resolution_rad)
        s_path = retreat_path(start, scene.is_valid, scene.checker.min_distance, **kw)
        g_paths = [retreat_path(g, scene.is_valid, scene.checker.min_distance, **kw) for g in goals]
        rest = budget - (plan.iterations if by_iterations else time.perf_counter() - t0)
        if rest <= 0:
            return PlanResult(None, time.perf_counter() - t0, np.inf, np.inf, 0, False)
        ends = np.array([g[-1] for g in g_paths])
        plan2 = self._run_planner(scene, s_path[-1], ends, rest, rng, deadline, certify=certify)
        elapsed = time.perf_counter() - t0
        if plan2.path is None:
            return PlanResult(None, elapsed, np.inf, np.inf, 0, plan2.hit_deadline)
        k = int(np.argmin(np.abs(ends - plan2.path[-1]).max(axis=1)))
        path = np.vstack([s_path, plan2.path[1:], g_paths[k][::-1][1:]])
        path[0], path[-1] = start, goals[k]
        cost = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        return PlanResult(path, elapsed, cost, first + plan2.first_solution_s, plan2.improvements, False,
                          plan.iterations + plan2.iterations)

    def _run_planner(self, scene, start, goals, budget_s, rng, deadline, give_up_s=None,
                     certify: bool | None = None) -> PlanResult:
        """One AIT* run; `budget_s` and `give_up_s` are termination checks in iterations mode."""
        c = self.config
        by_iterations = c.termination == "iterations"
        return self._planner(scene, certify).plan(
            np.asarray(start, dtype=np.float64),
            goals,
            budget_s=None if by_iterations else budget_s,
            seed=self._seed(rng),
            min_time_s=c.min_time_s,
            patience_s=c.convergence_patience_s,
            epsilon=c.convergence_epsilon,
            deadline=deadline,
            give_up_s=None if by_iterations else give_up_s,
            termination=c.termination,
            max_iterations=int(budget_s) if by_iterations else None,
            min_iterations=c.min_iterations,
            patience_iterations=c.convergence_patience_iterations,
            give_up_iterations=give_up_s if by_iterations else None,
        )

    def solve_pair(self, pair, rng: np.random.Generator) -> tuple[ExpertOutcome, ExpertOutcome]:
        """Forward and backward outcomes of a ProblemPair from one plan (see the module docstring)."""
        t0 = time.perf_counter()
        deadline = t0 + self.config.time_limit_s
        forward, backward = pair.problem("forward"), pair.problem("backward")
        scene = self._scene(forward.obstacles, finger_width_of(forward))
        if scene.checker.mesh_fingers:  # open grasps may sit < 2 mm from their object (robot.collision.spheres)
            scene.checker.taper_clearance_near(np.vstack([np.reshape(forward.start_config, (1, 7)), goal_configs_of(forward)]),
                                                _Scene.ENDPOINT_RADIUS_RAD)
        code = self._start_code(forward, scene)
        goals = None
        if code is None:
            goal_config = getattr(forward.goal, "config", None)
            if goal_config is not None:  # the pair's own goal first: a path ending there fits backward reversed
                goals = np.asarray(goal_config, dtype=np.float64).reshape(1, 7)
                if not scene.strictly_valid(goals)[0]:
                    goals, code = None, rc.GOAL_INVALID
                else:
                    goals = self._with_near_goals(forward, goals, scene, np.asarray(forward.start_config, dtype=np.float64))
            else:
                goals, code = self._goals(forward, scene, rng)
        if code is not None:
            # the two directions swap start and goal: forward's goal_invalid is backward's start_invalid
            swap = {rc.START_INVALID: rc.GOAL_INVALID, rc.GOAL_INVALID: rc.START_INVALID}
            half = (time.perf_counter() - t0) / 2
            return (
                ExpertOutcome.failure("forward", code, total_time_s=half),
                ExpertOutcome.failure("backward", swap.get(code, code), total_time_s=half),
            )
        plan = self._plan(forward.start_config, goals, scene, rng, deadline)
        if plan.path is None:
            code = rc.TIMEOUT if plan.hit_deadline else rc.NO_PLAN
            spent = time.perf_counter() - t0
            fwd = ExpertOutcome.failure("forward", code, plan_time_s=plan.time_s, total_time_s=spent)
            if code == rc.TIMEOUT or not self.config.backward_after_no_plan:
                return fwd, ExpertOutcome.failure("backward", code, plan_time_s=plan.time_s, total_time_s=0.0)
            bwd = self.solve(backward, rng, direction="backward")  # its own goal set: another problem
            return self._rescue_pair(fwd, bwd, forward, backward, scene, rng)
        reverse = plan.path[::-1].copy()
        b_start = np.asarray(backward.start_config, dtype=np.float64)
        reuse = np.abs(reverse[0] - b_start).max() <= 1e-6
        if not reuse and self.config.bridge_backward:
            # the plan ended at a near-start IK solution of the goal pose: join the backward start to
            # it by a straight joint-space segment when that is short and free (planner's resolution)
            if self._bridge_free(b_start, reverse[0], scene):
                reverse = np.vstack([b_start[None], reverse])
                reuse = True
        # the plan's cost is shared only when the backward direction reuses it
        shared = (time.perf_counter() - t0) / (2 if reuse else 1)
        fwd = self._finish("forward", plan.path, forward, scene, plan, shared, deadline, rng)
        if reuse:
            bwd = self._finish("backward", reverse, backward, scene, plan, shared, deadline, rng)
            if not bwd.accepted and rc.TIMEOUT not in bwd.error_codes and time.perf_counter() < deadline:
                # the reversed plan did not smooth/verify (e.g. high_jerk along a retreat): plan backward on its own
                spent = bwd.total_time_s
                bwd = self.solve(backward, rng, direction="backward")
                bwd = dataclasses.replace(bwd, total_time_s=bwd.total_time_s + spent)
        else:
            # the plan ended at another IK solution of the target: plan backward on its own
            bwd = self.solve(backward, rng, direction="backward")
        return self._rescue_pair(fwd, bwd, forward, backward, scene, rng)

    def _rescue_pair(self, fwd, bwd, forward, backward, scene: _Scene, rng):
        """(fwd, bwd) with a failed direction made from its accepted sibling (:meth:`_from_sibling`)
        when ``reverse_sibling`` is on and exactly one direction was accepted; a timeout stays one."""
        if not self.config.reverse_sibling or fwd.accepted == bwd.accepted:
            return fwd, bwd
        if fwd.accepted:
            if rc.TIMEOUT not in bwd.error_codes:
                bwd = self._from_sibling(fwd, backward, bwd, scene, rng)
        elif rc.TIMEOUT not in fwd.error_codes:
            fwd = self._from_sibling(bwd, forward, fwd, scene, rng)
        return fwd, bwd


__all__ = ["GlobalExpert", "GlobalExpertConfig"]
