"""Verification of a 50-step trajectory against its planning problem: the gate before anything is kept.

:func:`verify` returns every error code that applies (an empty tuple means accepted):

- ``env_collision`` / ``low_clearance`` (certified, the default): the *continuous* polyline through
  the 50 waypoints is proven to keep a mesh clearance of at least the required margin
  (``clearance_margin_m``, 2 mm by default, capped at half the clearance of the first and last configuration)
  by :mod:`robot.collision.certify` (conservative advancement: spheres first, pybullet's hull
  distances per link where the spheres cannot decide). ``env_collision`` when a checked
  configuration penetrates (hull distance < 0), ``low_clearance`` when the motion stays free but
  cannot be certified at the margin. ``certify=False`` restores the sampled check below.
- ``env_collision`` (sampled, ``certify=False``): any configuration in collision with the obstacles,
  at the 50 waypoints *and* between them (the polyline is sampled at ≤ 3° per joint). The mesh checkers of
  :class:`robot.collision.ensemble.CollisionEnsemble` decide in ``mode="any"`` (strict: a collision
  if any mesh checker reports one). The sphere checker only *screens*: a configuration whose sphere
  clearance exceeds ``screen_margin_m`` (default 0) is taken as free without the mesh check. This is
  sound because the fitted sphere model contains the convex hull of each link's collision mesh
  (robot.collision.spheres): sphere-free implies mesh-free. ``screen_margin_m=None`` disables
  screening (every configuration goes to the meshes).
- ``self_collision``: the ensemble's self-collision check at the same configurations. Screened the
  same way by spheres tested on every link pair the mesh checkers test (:func:`self_screen_checker`):
  sphere-self-free implies mesh-self-free, so only the flagged configurations reach the meshes.
- ``joint_limit``: any waypoint outside REAL_JOINT_LIMITS by more than 1e-5 rad (the polyline between
  in-limit waypoints stays in the box).
- ``miss_position`` (> 1 cm) and ``miss_orientation`` (> 15°): final `right_gripper` pose vs the
  requested target pose. When the goal has no pose, or is "any of several configurations"
  (``problem.target_from_configs``), the target is the FK of the goal configuration nearest to
  the final configuration. With ``symmetric_grasp=True`` a pose target T is judged against the
  nearer of T and T·Rz(π) (experts.grasp: the parallel gripper's symmetry).
- ``wrong_volume``: the final `right_gripper` origin outside the goal's support volume, or inside one
  of its negative volumes (skipped when the goal has no volume and no negative volumes).
- ``high_jerk``: max |third difference| of the 50 waypoints > 0.15 rad (the reference's test).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from experts import result as rc
from experts.certificate import EnvCertificate, certified_env, certified_self  # noqa: F401 (re-exported)
from experts.metrics import max_jerk, pose_errors
from experts.smoothing import interpolate_path
from robot.constants import FINGER_WIDTH, LIMIT_TOLERANCE, REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.transforms import quat_to_matrix


@dataclass(frozen=True)
class VerifyConfig:
    """Thresholds of :func:`verify` (defaults: the paper's and the reference's)."""

    # largest joint step [rad] between configurations checked for collision (3°)
    collision_resolution_rad: float = float(np.radians(3.0))
    # sphere clearance [m] above which a configuration is free without the mesh check; None: no screening
    screen_margin_m: float | None = 0.0
    position_tolerance_m: float = 0.01
    orientation_tolerance_deg: float = 15.0
    jerk_threshold_rad: float = 0.15
    limit_tolerance_rad: float = LIMIT_TOLERANCE
    # certify the continuous motion between waypoints (robot.collision.certify); False: sample it at
    # collision_resolution_rad as before (environment only; self collision is always sampled)
    certify: bool = True
    # minimum mesh clearance [m] over the certified motion (capped at half the clearance of the
    # trajectory's first and last configuration); below it: low_clearance. 2 mm, not the 5 mm first
    # asked for: at 5 mm Global cubby success fell by 7.5 points and its cubby / dresser throughput
    # under 10,000 per CPU-hour, even with the planner rule (40 per type; docs/benchmarks.md)
    clearance_margin_m: float = 0.002
    # halvings per segment of the mesh stage of the certificate
    certify_max_depth: int = 14
    # with certify: self collision certified too (sphere gaps, then pybullet's hull-hull distances per
    # link pair; experts.certificate.certified_self); False: sampled at collision_resolution_rad
    certify_self: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.clearance_margin_m <= 0.1:
            raise ValueError(f"clearance_margin_m must be in [0, 0.1] m, got {self.clearance_margin_m!r}")
        for name in ("certify", "certify_self"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if not 1 <= self.certify_max_depth <= 30:
            raise ValueError(f"certify_max_depth must be in [1, 30], got {self.certify_max_depth!r}")
        if not 0 < self.collision_resolution_rad <= 0.5:
            raise ValueError(f"collision_resolution_rad must be in (0, 0.5], got {self.collision_resolution_rad!r}")
        if self.screen_margin_m is not None and self.screen_margin_m < 0:
            raise ValueError(f"screen_margin_m must be >= 0 or None, got {self.screen_margin_m!r}")
        for name in ("position_tolerance_m", "orientation_tolerance_deg", "jerk_threshold_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")


#: Largest joint difference [rad] between a trajectory's first waypoint and the problem's start
#: (``start_mismatch`` beyond it; float32 storage rounds a joint by < 3e-7 rad).
START_TOLERANCE_RAD = 1e-5


def within_limits(q: np.ndarray, tol: float = LIMIT_TOLERANCE) -> np.ndarray:
    """bool (B,): every joint of each configuration (B, 7) within REAL_JOINT_LIMITS ± tol."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2:
        q = q.reshape(1, -1)
    lo, hi = (_LOW, _HIGH) if tol == LIMIT_TOLERANCE else (REAL_JOINT_LIMITS[:, 0] - tol, REAL_JOINT_LIMITS[:, 1] + tol)
    return ((q >= lo) & (q <= hi)).all(axis=1)


#: REAL_JOINT_LIMITS widened by LIMIT_TOLERANCE (the bounds within_limits tests by default; constants).
_LOW = REAL_JOINT_LIMITS[:, 0] - LIMIT_TOLERANCE
_HIGH = REAL_JOINT_LIMITS[:, 1] + LIMIT_TOLERANCE
_LOW.flags.writeable = False
_HIGH.flags.writeable = False


def limit_bounds() -> tuple[np.ndarray, np.ndarray]:
    """The inclusive joint bounds (low (7,), high (7,)) [rad] that :func:`within_limits` tests by
    default (REAL_JOINT_LIMITS ± LIMIT_TOLERANCE), read-only: for fused checks such as
    robot.collision.spheres.SphereChecker.free."""
    return _LOW, _HIGH


def points_in_cuboid(points: np.ndarray, cuboid) -> np.ndarray:
    """bool (P,): points (P, 3) [m, base frame] inside an oriented cuboid (center, dims, quat wxyz)."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    R = quat_to_matrix(np.asarray(cuboid.quat, dtype=np.float64))
    local = (points - np.asarray(cuboid.center, dtype=np.float64)) @ R  # Rᵀ (p − c)
    half = 0.5 * np.asarray(cuboid.dims, dtype=np.float64)
    return np.all(np.abs(local) <= half, axis=1)


def target_pose_for(problem, final_config: np.ndarray, symmetric_grasp: bool = False) -> np.ndarray:
    """The requested `T_target_in_base` (4, 4): the goal's pose, else the FK of the nearest goal config.

    A problem with ``target_from_configs`` True (a goal of several configurations, any of them) is
    judged against the FK of the goal configuration nearest (max joint difference) to the final one.
    With `symmetric_grasp`, a pose goal T gives the one of T, T·Rz(π) whose rotation is nearer to
    the hand's at `final_config` (experts.grasp.nearer_twin): the target the trajectory reached.
    """
    goal = problem.goal
    pose = getattr(goal, "pose", None)
    if pose is not None and not getattr(problem, "target_from_configs", False):
        pose = np.asarray(pose, dtype=np.float64)
        if symmetric_grasp:
            from experts.grasp import nearer_twin

            return nearer_twin(pose, eef_pose(np.asarray(final_config, dtype=np.float64)[None])[0, :3, :3])
        return pose
    configs = goal_configs_of(problem)
    if configs.shape[0] == 0:
        raise ValueError("the goal has neither a pose nor configurations")
    nearest = configs[np.argmin(np.abs(configs - final_config).max(axis=1))]
    return eef_pose(nearest[None])[0]


def goal_configs_of(problem) -> np.ndarray:
    """(K, 7) goal configurations of a problem: its goal_configs, else the goal candidate's config."""
    configs = getattr(problem, "goal_configs", None)
    if configs is not None and np.asarray(configs).size:
        return np.asarray(configs, dtype=np.float64).reshape(-1, 7)
    config = getattr(problem.goal, "config", None)
    if config is not None:
        return np.asarray(config, dtype=np.float64).reshape(-1, 7)
    return np.zeros((0, 7))


def finger_width_of(problem) -> float:
    """The finger opening [m per finger] a problem is planned and checked with (default FINGER_WIDTH)."""
    return float(getattr(problem, "finger_width", FINGER_WIDTH))


def self_screen_checker(obstacles, *, finger_width: float = FINGER_WIDTH):
    """A SphereChecker that may *screen* the mesh self-collision check (and the env check).

    It tests every link pair the mesh checkers test (their ignore list,
    ``robot.collision.pairs.MESH_SELF_COLLISION_IGNORE``, instead of the sphere model's longer
    one), so, as the fitted spheres contain each link's collision hull, a configuration it calls
    self-free is self-free for both mesh checkers. Environment answers are the usual sphere ones.
    """
    from robot.collision.pairs import MESH_SELF_COLLISION_IGNORE as MESH_IGNORE
    from robot.collision.spheres import SphereChecker

    return SphereChecker(obstacles, self_collision_ignore=MESH_IGNORE, finger_width=finger_width)


def collision_codes(
    configs: np.ndarray,
    obstacles,
    *,
    ensemble=None,
    spheres=None,
    screen_margin_m: float | None = 0.0,
    self_screen=None,
    ensemble_factory=None,
    env: bool = True,
    finger_width: float = FINGER_WIDTH,
) -> tuple[str, ...]:
    """env_collision / self_collision for configurations (B, 7) [rad], with the full ensemble.

    ``env=False`` skips the environment test (verify certifies it instead). Checkers built here use
    `finger_width` [m per finger]; prebuilt ones must have been built with it.

    The ensemble is `ensemble`, else `ensemble_factory()`, else a new CollisionEnsemble, obtained
    only when some configuration needs the meshes (with screening, often none does).

    With screening (``screen_margin_m`` not None) the mesh checkers only see the configurations the
    spheres flag: env with `spheres` (any SphereChecker; built when None), self with `self_screen`
    (a :func:`self_screen_checker` for the same obstacles; built when None). Both screens are exact.
    """
    def get_ensemble():
        nonlocal ensemble
        if ensemble is None:
            if ensemble_factory is not None:
                ensemble = ensemble_factory()
            else:
                from robot.collision.ensemble import CollisionEnsemble

                ensemble = CollisionEnsemble(obstacles, finger_width=finger_width)
        return ensemble

    codes = []
    to_check = self_check = configs
    if screen_margin_m is not None:
        if self_screen is None:
            self_screen = self_screen_checker(obstacles, finger_width=finger_width)
        if spheres is None:
            spheres = self_screen
        if not env:
            flagged = np.zeros(configs.shape[0], dtype=bool)
        elif screen_margin_m == 0.0:
            flagged = np.asarray(spheres.env_collision(configs), dtype=bool)
        else:
            flagged = ~(np.asarray(spheres.min_distance(configs)) > screen_margin_m)
        to_check = configs[flagged]
        self_check = configs[np.asarray(self_screen.self_collision(configs), dtype=bool)]
    if env and to_check.shape[0] and np.any(get_ensemble().env_collision(to_check, mode="any")):
        codes.append(rc.ENV_COLLISION)
    if self_check.shape[0] and np.any(get_ensemble().self_collision(self_check)):
        codes.append(rc.SELF_COLLISION)
    return tuple(codes)


@dataclass(frozen=True)
class VerifyReport:
    """:func:`verify_report`'s result: the error codes and the trajectory's minimum clearance [m]
    (mesh distance over the certified motion, :class:`EnvCertificate`; NaN when not certified)."""

    codes: tuple[str, ...]
    min_clearance_m: float


def verify(
    trajectory: np.ndarray,
    problem,
    *,
    config: VerifyConfig | None = None,
    ensemble=None,
    spheres=None,
    self_screen=None,
    ensemble_factory=None,
    symmetric_grasp: bool = False,
) -> tuple[str, ...]:
    """Every error code that applies to a trajectory for a problem (empty: accepted).

    The codes of :func:`verify_report` (same arguments).
    """
    return verify_report(trajectory, problem, config=config, ensemble=ensemble, spheres=spheres,
                         self_screen=self_screen, ensemble_factory=ensemble_factory,
                         symmetric_grasp=symmetric_grasp).codes


def verify_report(
    trajectory: np.ndarray,
    problem,
    *,
    config: VerifyConfig | None = None,
    ensemble=None,
    spheres=None,
    self_screen=None,
    ensemble_factory=None,
    symmetric_grasp: bool = False,
) -> VerifyReport:
    """Every error code that applies to a trajectory for a problem (empty: accepted), and its clearance.

    Args:
        trajectory: (50, 7) joint positions [rad] (any T ≥ 1 works).
        problem: a :class:`scenes.problem.PlanningProblem` (start_config, goal: Candidate with
            pose (4, 4) or None, volume, negative_volumes; obstacles; goal_configs (K, 7)).
        config: :class:`VerifyConfig`.
        ensemble: a prebuilt CollisionEnsemble for `problem.obstacles` (built when None).
        spheres: a prebuilt SphereChecker (only used when screening is enabled).
        self_screen: a prebuilt :func:`self_screen_checker` (only used when screening is enabled).
        ensemble_factory: called for the ensemble when `ensemble` is None and the meshes are needed.
        symmetric_grasp: judge the final pose against the nearer of T, T·Rz(π) (see
            :func:`target_pose_for`).

    Returns:
        :class:`VerifyReport`: error codes sorted as :data:`experts.result.ERROR_CODES`, and the
        minimum clearance (NaN with ``certify=False``).
    """
    config = config or VerifyConfig()
    checkers = dict(ensemble=ensemble, spheres=spheres, self_screen=self_screen, ensemble_factory=ensemble_factory)
    return _report(trajectory, problem, config, checkers, symmetric_grasp)


def _report(trajectory, problem, config: VerifyConfig, checkers: dict, symmetric_grasp: bool,
            self_collides: bool = False) -> VerifyReport:
    """The body of :func:`verify_report`; ``self_collides`` (certified self check only): the
    trajectory is already known to be self-colliding (:func:`verify_batch`'s screen)."""
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 7:
        raise ValueError(f"trajectory must have shape (T, 7), got {traj.shape}")
    codes = start_and_limit_codes(traj, problem, config)
    if config.certify:
        collision, min_clearance = _certified_codes(traj, problem, config, **checkers, self_collides=self_collides)
    else:
        dense = interpolate_path(traj, config.collision_resolution_rad)
        collision = collision_codes(dense, problem.obstacles, screen_margin_m=config.screen_margin_m,
                                    finger_width=finger_width_of(problem), **checkers)
        min_clearance = float("nan")
    codes.extend(collision)
    codes.extend(goal_codes(traj, problem, config, symmetric_grasp))
    return VerifyReport(rc.sort_codes(codes), min_clearance)


def start_and_limit_codes(traj: np.ndarray, problem, config: VerifyConfig) -> list[str]:
    """``start_mismatch`` when the trajectory (T, 7) does not begin at the problem's start
    configuration (within START_TOLERANCE_RAD on every joint), ``joint_limit`` when a waypoint
    leaves the joint limits (widened by ``config.limit_tolerance_rad``)."""
    codes: list[str] = []
    start = getattr(problem, "start_config", None)
    if start is not None and np.abs(traj[0] - np.asarray(start, dtype=np.float64)).max() > START_TOLERANCE_RAD:
        codes.append(rc.START_MISMATCH)
    if not np.all(within_limits(traj, config.limit_tolerance_rad)):
        codes.append(rc.JOINT_LIMIT)
    return codes


def verify_batch(
    trajectories,
    problems,
    *,
    config: VerifyConfig | None = None,
    spheres=None,
    self_screen=None,
    ensemble_factory=None,
    symmetric_grasp: bool = False,
    contact_margin_m: float = 1e-6,
) -> list[VerifyReport]:
    """:func:`verify_report` of many trajectories of one scene: the same reports, far fewer mesh queries.

    Every problem must have the same obstacles and finger width (one scene; the checkers are
    shared). With the certified self check (the default) a batched screen runs first over every
    waypoint of every trajectory (:func:`self_contact`): a trajectory with a waypoint whose sphere
    gap *and* hull-hull distance are below ``-contact_margin_m`` fails the self certificate (its
    sphere stage leaves the segments at that waypoint open, its mesh stage evaluates their ends,
    that waypoint among them, and stops on the contact), so ``self_collision`` is recorded without
    running it; every other trajectory, and everything else (limits, the environment certificate,
    goal codes), goes through :func:`verify_report`'s own steps unchanged.

    Args:
        trajectories: sequence of (T_i, 7) [rad], T_i ≥ 1.
        problems: one :class:`scenes.problem.PlanningProblem` per trajectory (shared obstacles).
        spheres, self_screen, ensemble_factory: shared checkers as for :func:`verify_report`
            (built once here when None).
        contact_margin_m: depth [m] a contact must exceed to be decided by the screen (rounding
            guard; shallower contacts go to the certificate).

    Returns:
        one :class:`VerifyReport` per trajectory, equal to ``verify_report(trajectory, problem, ...)``.
    """
    config = config or VerifyConfig()
    if not problems:
        return []
    obstacles, fw = problems[0].obstacles, finger_width_of(problems[0])
    if any(finger_width_of(p) != fw for p in problems):
        raise ValueError("verify_batch: all problems must have the same finger width (one scene)")
    if self_screen is None:
        self_screen = self_screen_checker(obstacles, finger_width=fw)
    if ensemble_factory is None:
        from experts.certificate import lazy_ensemble

        ensemble_factory = lazy_ensemble(obstacles, fw)
    trajs = [np.atleast_2d(np.asarray(t, dtype=np.float64)) for t in trajectories]
    known = np.zeros(len(trajs), dtype=bool)
    if config.certify and config.certify_self:
        known = self_contact(trajs, self_screen, ensemble_factory, contact_margin_m)
    checkers = dict(ensemble=None, spheres=spheres, self_screen=self_screen, ensemble_factory=ensemble_factory)
    return [_report(t, p, config, checkers, symmetric_grasp, bool(k)) for t, p, k in zip(trajs, problems, known)]


def self_contact(trajectories, self_screen, get_ensemble, margin_m: float = 1e-6) -> np.ndarray:
    """bool (N,): trajectory i has a waypoint with hull-hull self contact deeper than `margin_m`.

    One sphere call over all waypoints (the self pairs of `self_screen`, a
    :func:`self_screen_checker`), then one pybullet call (``get_ensemble().pybullet``) at each
    trajectory's waypoint of deepest sphere overlap, for the trajectories whose overlap is deeper
    than `margin_m`. The spheres contain the hulls, so a waypoint in hull contact overlaps its
    spheres too.
    """
    from robot.collision.certify import self_mesh_distance_fn, self_sphere_distance_fn

    lengths = np.array([len(t) for t in trajectories], dtype=np.int64)
    out = np.zeros(len(lengths), dtype=bool)
    if not len(lengths):
        return out
    q = np.concatenate(trajectories)
    sfn, _ = self_sphere_distance_fn(self_screen)
    gap = sfn(q).min(axis=1, initial=np.inf)  # (ΣT,)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    owner = np.repeat(np.arange(len(lengths)), lengths)
    # per trajectory, its waypoint of smallest gap (lexsort: by trajectory, then gap; first of each)
    order = np.lexsort((gap, owner))
    deepest = order[starts]
    cand = np.flatnonzero(gap[deepest] < -margin_m)
    if cand.size:
        mfn, _ = self_mesh_distance_fn(get_ensemble().pybullet)
        hull = mfn(q[deepest[cand]]).min(axis=1, initial=np.inf)
        out[cand] = hull < -margin_m
    return out


def _certified_codes(traj: np.ndarray, problem, config: VerifyConfig, *, ensemble, spheres, self_screen,
                     ensemble_factory, self_collides: bool = False) -> tuple[tuple[str, ...], float]:
    """Collision codes and min clearance [m] of `traj` (T, 7) by the certificates
    (experts.certificate): environment at the margin, self collision certified or sampled
    (``self_collides``: known to fail the self certificate, which is then skipped)."""
    fw = finger_width_of(problem)
    holder = [ensemble]

    def get_ensemble():
        if holder[0] is None:
            if ensemble_factory is not None:
                holder[0] = ensemble_factory()
            else:
                from robot.collision.ensemble import CollisionEnsemble

                holder[0] = CollisionEnsemble(problem.obstacles, finger_width=fw)
        return holder[0]

    if self_screen is None and (config.screen_margin_m is not None or config.certify_self):
        self_screen = self_screen_checker(problem.obstacles, finger_width=fw)
    cert = certified_env(traj, problem.obstacles, margin_m=config.clearance_margin_m,
                         spheres=spheres if spheres is not None else self_screen, get_ensemble=get_ensemble,
                         max_depth=config.certify_max_depth)
    codes = [] if cert.code is None else [cert.code]
    if config.certify_self and self_collides:
        codes.append(rc.SELF_COLLISION)
    elif config.certify_self:
        code = certified_self(traj, self_screen, get_ensemble, max_depth=config.certify_max_depth)
        codes += [] if code is None else [code]
    else:
        dense = interpolate_path(traj, config.collision_resolution_rad)
        codes += collision_codes(
            dense, problem.obstacles, ensemble=holder[0], spheres=spheres, screen_margin_m=config.screen_margin_m,
            self_screen=self_screen, ensemble_factory=get_ensemble, env=False, finger_width=fw,
        )
    return tuple(codes), cert.min_clearance_m


def goal_codes(traj: np.ndarray, problem, config: VerifyConfig, symmetric_grasp: bool = False) -> tuple[str, ...]:
    """miss_position / miss_orientation / wrong_volume / high_jerk of a trajectory (T, 7) [rad]."""
    codes = []
    final_pose = eef_pose(traj[-1:])[0]
    target = target_pose_for(problem, traj[-1], symmetric_grasp)
    pos_err, rot_err = pose_errors(final_pose, target)
    if pos_err > config.position_tolerance_m:
        codes.append(rc.MISS_POSITION)
    if rot_err > config.orientation_tolerance_deg:
        codes.append(rc.MISS_ORIENTATION)
    if _wrong_volume(final_pose[:3, 3], problem.goal):
        codes.append(rc.WRONG_VOLUME)
    if max_jerk(traj) > config.jerk_threshold_rad:
        codes.append(rc.HIGH_JERK)
    return tuple(codes)


def _wrong_volume(hand_position: np.ndarray, goal) -> bool:
    volume = getattr(goal, "volume", None)
    negatives = tuple(getattr(goal, "negative_volumes", ()) or ())
    if volume is not None and not points_in_cuboid(hand_position, volume)[0]:
        return True
    return any(points_in_cuboid(hand_position, v)[0] for v in negatives)
