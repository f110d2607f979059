"""Start/target candidates: task-oriented target poses per scene type and neutral configurations,
each with a collision-free configuration and a collision-free floating gripper at its pose.

Posture rule (``CandidateConfig.ik_rule = "posture"``, the default; docs/scenes.md): a task
candidate's configuration is the collision-free IK solution of its pose nearest NEUTRAL_CONFIG in
the weighted joint metric of robot.ik.posture_distance, over an even sweep of q7
(robot.ik.posture_ik_many). Every start and goal of a scene therefore sits on the neutral posture's
IK branch where that branch is free, so a start and a goal with nearby poses have nearby
configurations. ("random": the first free solution over random q7 draws in random branch order,
the behaviour before; start and goal then usually sit on different branches.)

Target orientations (``right_gripper`` frame; its z axis is the approach direction):
- tabletop: rpy with roll U(3π/4, 5π/4), pitch U(±π/8), yaw U(±π/2) (a grasp from above) at a
  point over the task region, lifted onto an object's top when within 1 cm of its footprint, plus
  a height low + (high − low)(1 − √U) above the surface;
- cubby pocket: z = (cos θ, sin θ, 0), x = (0, 0, −1) in the cubby frame, θ ~ U(±π/4), position
  uniform in the pocket (pointing into it);
- drawer: z = (0, 0, −1), x = (sin θ, −cos θ, 0) in the dresser frame (θ from the direction into
  the dresser; at yaw π/2 this is the reference's base-frame (cos θ, sin θ, 0)), θ ~ U(±π/4),
  position uniform in the exposed interior shrunk by 5 cm (pointing down into it).

Neutral candidates: NEUTRAL_CONFIG + U(neutral_noise) per joint (symmetric by default; the
reference's one-sided U(0, 0.25) is a known flaw), clipped to the real limits.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from robot.collision.scene_checks import SceneCheckers
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.transforms import make_pose, quat_to_matrix, rpy_to_matrix
from scenes.config import CandidateConfig, TabletopConfig
from scenes.problem import Candidate, Scene
from scenes.registry import resolve
from scenes.volumes import sample_in

__all__ = [
    "sample_target_poses",
    "task_candidates",
    "neutral_candidates",
    "default_checker",
    "CandidateChecks",
]


# ---- target pose samplers: (scene, region index or None, n, rng) -> (n, 4, 4) ---------------------
def _footprint_distance(objects: list[dict], xy: np.ndarray) -> np.ndarray:
    """Horizontal distance [m] of points xy (n, 2) to each object's footprint -> (n, k)."""
    out = np.empty((len(xy), len(objects)))
    for j, o in enumerate(objects):
        d = xy - np.asarray(o["center"][:2])
        if o["kind"] == "cylinder":
            out[:, j] = np.maximum(np.linalg.norm(d, axis=1) - o["radius"], 0.0)
        else:
            c, s = np.cos(o["yaw"]), np.sin(o["yaw"])
            local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
            out[:, j] = np.linalg.norm(np.maximum(np.abs(local) - o["side"] / 2, 0.0), axis=1)
    return out


def _tabletop_poses(scene: Scene, region: int | None, n: int, rng: np.random.Generator) -> np.ndarray:
    cfg = scene.config if isinstance(scene.config, TabletopConfig) else TabletopConfig()
    p = scene.params
    x0, x1, y0, y1 = p["task_region"]
    xy = np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], axis=1)
    base = np.full(n, float(p["height"]))
    objects = p["objects"]
    if objects:
        dist = _footprint_distance(objects, xy)
        tops = np.array([o["center"][2] + o["height"] / 2 for o in objects])
        near = dist <= cfg.target_lift_distance
        lifted = np.where(near, tops[None, :], -np.inf).max(axis=1)
        base = np.where(near.any(axis=1), lifted, base)
    lo, hi = cfg.target_height
    z = base + lo + (hi - lo) * (1.0 - np.sqrt(rng.random(n)))
    rpy = np.stack(
        [
            rng.uniform(*cfg.target_roll, n),
            rng.uniform(*cfg.target_pitch, n),
            rng.uniform(*cfg.target_yaw, n),
        ],
        axis=1,
    )
    return make_pose(rpy_to_matrix(rpy), np.concatenate([xy, z[:, None]], axis=1))


def _regions_for(scene: Scene, region: int | None, n: int, rng: np.random.Generator) -> np.ndarray:
    if region is not None:
        return np.full(n, int(region))
    return rng.integers(len(scene.regions), size=n)


def _frames_from_axes(x_axis: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=-1)


def _pocket_poses(scene: Scene, region: int | None, n: int, rng: np.random.Generator) -> np.ndarray:
    cfg = scene.config
    which = _regions_for(scene, region, n, rng)
    theta = rng.uniform(cfg.target_theta[0], cfg.target_theta[1], n)
    pos = np.empty((n, 3))
    rot = np.empty((n, 3, 3))
    z = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)
    x = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    local = _frames_from_axes(x, z)
    for r in np.unique(which):
        m = which == r
        box = scene.regions[r].box
        pos[m] = sample_in(box, int(m.sum()), rng)
        rot[m] = quat_to_matrix(box.quat) @ local[m]
    return make_pose(rot, pos)


def _drawer_poses(scene: Scene, region: int | None, n: int, rng: np.random.Generator) -> np.ndarray:
    cfg = scene.config
    which = _regions_for(scene, region, n, rng)
    # θ is measured from the direction into the dresser (−y of the dresser frame): at yaw = π/2,
    # a dresser facing the robot, this is the reference's base-frame x-axis (cos θ, sin θ, 0), and
    # the hand's long side (its y axis) runs along the drawer's width.
    theta = rng.uniform(cfg.target_theta[0], cfg.target_theta[1], n)
    x = np.stack([np.sin(theta), -np.cos(theta), np.zeros(n)], axis=1)
    z = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (n, 3))
    local = _frames_from_axes(x, z)
    pos = np.empty((n, 3))
    rot = np.empty((n, 3, 3))
    for r in np.unique(which):
        m = which == r
        box = scene.regions[r].box
        pos[m] = sample_in(box, int(m.sum()), rng)
        rot[m] = quat_to_matrix(box.quat) @ local[m]
    return make_pose(rot, pos)


def sample_target_poses(scene: Scene, n: int, rng: np.random.Generator, region: int | None = None) -> np.ndarray:
    """n task-oriented target poses T_right_gripper_in_base (n, 4, 4) in `region` (an index into
    scene.regions; None: a random region per pose; ignored for tabletop)."""
    return resolve(scene.scene_type, "target_sampler")(scene, region, n, rng)


# ---- collision checks ----------------------------------------------------------------------------
class CandidateChecks:
    """The checks a candidate must pass, against one scene's obstacles at one finger opening.

    ``fast`` (the sphere model: arm and floating gripper; robot.collision.scene_checks.SceneCheckers
    .spheres, finger-only contacts decided by the meshes off the default opening) screens every
    draw; ``ensemble`` (pybullet + FCL meshes) re-checks the survivors when ``verify`` is set. Both
    come from one :class:`~robot.collision.scene_checks.SceneCheckers` (``checkers``), the cache the
    experts use too.

    Args:
        obstacles: the scene (robot base frame).
        verify: re-check candidates with the mesh ensemble.
        fast: a screening checker to use instead of the cache's sphere model.
        finger_width: opening of each finger [m] (0 to 0.04; default 0.025, the paper's) the
            candidates' arm and floating gripper are checked with.
        checkers: an existing SceneCheckers of `obstacles` at `finger_width` to share.
    """

    def __init__(self, obstacles, verify: bool = True, fast=None, *, finger_width: float = FINGER_WIDTH,
                 checkers: SceneCheckers | None = None):
        if checkers is not None and not checkers.serves(obstacles, finger_width):
            raise ValueError("checkers must be a SceneCheckers of these obstacles at this finger_width")
        self.checkers = checkers if checkers is not None else SceneCheckers(obstacles, finger_width)
        self.obstacles = obstacles
        self.finger_width = self.checkers.finger_width
        self.fast = fast if fast is not None else self.checkers.spheres
        self.verify = verify

    @property
    def ensemble(self):
        return self.checkers.ensemble

    def gripper_free(self, poses: np.ndarray) -> np.ndarray:
        """bool (B,): the floating gripper at poses (B, 4, 4) touches nothing."""
        if len(poses) == 0:
            return np.zeros(0, dtype=bool)
        return ~np.asarray(self.fast.gripper_collision(poses), dtype=bool)

    def arm_free(self, q: np.ndarray) -> np.ndarray:
        """bool (B,): configurations (B, 7) free of environment and self collision (fast model)."""
        if len(q) == 0:
            return np.zeros(0, dtype=bool)
        return ~np.asarray(self.fast.in_collision(q), dtype=bool)

    def verified(self, q: np.ndarray) -> np.ndarray:
        """bool (B,): free by every checker of the ensemble (or True when verify is off)."""
        if not self.verify or len(q) == 0:
            return np.ones(len(q), dtype=bool)
        return ~np.asarray(self.ensemble.in_collision(q, mode="any"), dtype=bool)

    def close(self) -> None:
        """Release the ensemble's pybullet body (safe to call twice)."""
        self.checkers.close()


def default_checker(obstacles, verify: bool = True, finger_width: float = FINGER_WIDTH) -> CandidateChecks:
    return CandidateChecks(obstacles, verify=verify, finger_width=finger_width)


# ---- candidate sets -------------------------------------------------------------------------------
def task_candidates(
    scene: Scene,
    n: int,
    rng: np.random.Generator,
    region: int | None = None,
    checks: CandidateChecks | None = None,
    config: CandidateConfig | None = None,
    *,
    finger_width: float = FINGER_WIDTH,
) -> list[Candidate]:
    """Up to n task-oriented candidates in `region` (None: any region of the scene).

    Each round draws ``config.batch`` poses, keeps those where the floating gripper is free, solves
    collision-free IK for them (by ``config.ik_rule``: the posture rule nearest NEUTRAL_CONFIG by
    default) and keeps the ensemble-verified solutions, in pose order; at most
    ``config.max_rounds`` rounds. Every candidate's position lies in its region's box, so inside its
    support volume. Without `checks`, the candidates are checked at `finger_width` [m per finger].

    The ensemble checks only as many of a round's solutions as the set still needs
    (:func:`_first_verified`): the candidates are those of checking them all.
    """
    from robot.ik import collision_free_ik_many

    cfg = config or CandidateConfig()
    checks = checks or default_checker(scene.obstacles, cfg.verify_with_ensemble, finger_width)
    out: list[Candidate] = []
    for _ in range(cfg.max_rounds):
        if len(out) >= n:
            break
        which = _regions_for(scene, region, cfg.batch, rng) if scene.regions else np.full(cfg.batch, -1)
        poses = np.empty((cfg.batch, 4, 4))
        for r in np.unique(which):
            m = which == r
            poses[m] = sample_target_poses(scene, int(m.sum()), rng, None if r < 0 else int(r))
        keep = checks.gripper_free(poses)
        poses, which = poses[keep], which[keep]
        if len(poses) == 0:
            continue
        if cfg.ik_rule == "posture":
            poses, configs, found = _posture_configs(poses, checks, cfg)
        else:
            configs, found = collision_free_ik_many(
                scene.obstacles, poses, rng, retries=cfg.ik_retries, checker=checks.fast
            )
        poses, which, configs = poses[found], which[found], configs[found]
        for i in _first_verified(checks, configs, n - len(out)):
            out.append(_task_candidate(scene, configs[i], poses[i], int(which[i])))
    return out


def _first_verified(checks: CandidateChecks, q: np.ndarray, need: int) -> np.ndarray:
    """Indices of the first `need` configurations of q (B, 7) the ensemble verifies, in order.

    The mesh ensemble costs milliseconds a configuration against microseconds for the screens and
    the IK before it, and a set usually needs fewer candidates than a round finds (one, with the
    default config's single pair a scene): configurations are verified `need − found` at a time,
    in order, until enough pass. Each verdict depends on its configuration alone, so the
    candidates are those of verifying the whole round and keeping the first `need`.
    """
    keep: list[int] = []
    start = 0
    while len(keep) < need and start < len(q):
        stop = start + need - len(keep)
        keep.extend(start + np.flatnonzero(checks.verified(q[start:stop])))
        start = stop
    return np.asarray(keep, dtype=np.int64)


def _task_candidate(scene: Scene, q: np.ndarray, pose: np.ndarray, region: int) -> Candidate:
    """The task Candidate at configuration q (7,) and pose (4, 4) of scene region `region` (< 0:
    none, tabletop): with the region's support volume and negative volumes."""
    if region < 0:
        return Candidate(q, pose, kind="task")
    reg = scene.regions[region]
    return Candidate(q, pose, volume=scene.volumes[reg.volume], negative_volumes=scene.negative_volumes(reg.volume),
                     kind="task", region=reg.name)


#: Rz(π) in the gripper frame: T·_FLIP is T's symmetric twin (experts.grasp holds the experts' copy;
#: scenes/ imports nothing from experts/).
_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


def _posture_configs(poses: np.ndarray, checks: CandidateChecks, cfg: CandidateConfig):
    """The posture rule for poses (P, 4, 4): (poses, configs (P, 7), found (P,)).

    With ``cfg.symmetric_grasp`` each pose is first replaced by its twin (T or T·Rz(π)) nearer in
    rotation to the neutral hand (FK(NEUTRAL_CONFIG)), a smooth choice, so nearby targets pick the
    same twin; when that twin has no free solution (or its floating gripper collides), the other
    one is tried.
    """
    from robot.ik import posture_ik_many
    from robot.transforms import rotation_angle

    def solve(t):
        return posture_ik_many(None, t, NEUTRAL_CONFIG, checker=checks.fast, q7_samples=cfg.ik_q7_samples)

    if not cfg.symmetric_grasp:
        configs, found = solve(poses)
        return poses, configs, found
    flipped = poses @ _FLIP
    r_neutral = eef_pose(NEUTRAL_CONFIG[None])[0, :3, :3]
    use_flip = rotation_angle(r_neutral, flipped[:, :3, :3]) < rotation_angle(r_neutral, poses[:, :3, :3])
    use_flip &= checks.gripper_free(flipped)
    first = np.where(use_flip[:, None, None], flipped, poses)
    configs, found = solve(first)
    miss = np.flatnonzero(~found)
    if miss.size:
        other = np.where(use_flip[miss, None, None], poses[miss], flipped[miss])
        other_ok = use_flip[miss] | checks.gripper_free(other)
        c2, f2 = solve(other)
        f2 &= other_ok
        first[miss[f2]] = other[f2]
        configs[miss[f2]] = c2[f2]
        found[miss[f2]] = True
    return first, configs, found


def neutral_candidates(
    scene: Scene,
    n: int,
    rng: np.random.Generator,
    checks: CandidateChecks | None = None,
    config: CandidateConfig | None = None,
    *,
    finger_width: float = FINGER_WIDTH,
) -> list[Candidate]:
    """Up to n neutral candidates: NEUTRAL_CONFIG + U(config.neutral_noise) per joint, clipped to
    the real limits, free of collision (arm and gripper), verified by the ensemble (without
    `checks`: all at `finger_width` [m per finger])."""
    cfg = config or CandidateConfig()
    checks = checks or default_checker(scene.obstacles, cfg.verify_with_ensemble, finger_width)
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    out: list[Candidate] = []
    for _ in range(cfg.max_rounds):
        if len(out) >= n:
            break
        q = NEUTRAL_CONFIG + rng.uniform(cfg.neutral_noise[0], cfg.neutral_noise[1], (cfg.batch, 7))
        q = np.clip(q, lo, hi)
        poses = eef_pose(q)
        keep = checks.arm_free(q) & checks.gripper_free(poses)
        q, poses = q[keep], poses[keep]
        for i in _first_verified(checks, q, n - len(out)):
            out.append(Candidate(q[i], poses[i], kind="neutral"))
    return out
