"""Inverse kinematics of the Panda's `right_gripper`: closed form with q7 as the redundancy
parameter, every branch verified by FK, collision-free IK over random q7 draws, and the posture
rule (:func:`posture_ik_many`, :func:`ranked_ik`): the collision-free solution nearest a reference
configuration in a weighted joint metric over a dense, even q7 sweep (docs/scenes.md).

The derivation (frames, and which joint angle comes from which geometric relation) is in
:mod:`robot.ik_closed_form`; refinement of near-miss branches in :mod:`robot.ik_refine`. The hot part
of :func:`ik_batch` (closed form, wrap, limits, FK check) runs in the numba kernel
:mod:`robot._ik_kernels`, which follows the numpy steps of :mod:`robot.ik_closed_form` (the tests
hold it to them).

Verification: FK of each in-limit branch must reproduce the pose within 1e-6 m and 1e-5 rad. A branch
that misses by less than a coarse bound (1 cm / 0.1 rad; near singularities the closed form loses
digits) gets a few damped least-squares Newton steps on all seven joints
(:func:`robot.kinematics.eef_jacobian`); it is kept if it then passes the check and the limits, else
dropped. Branches that coincide (within 1e-9 rad, e.g. a double root at a workspace boundary) are
reported once.

Accuracy (100,000 random in-limit configurations, IK at their own q7): every pose is reached, and the
original configuration is among the solutions (to 1e-6 rad) for all but 0.002 %: those have
q5 ≈ ±π/2, where the two q6 roots merge and ``acos`` near ±1 keeps only half the digits; the
returned solution there is ~1e-6 rad from the original and passes the FK check. Near the shoulder
singularity (sin q2 → 0) q1 and q3 are ill-defined individually; a different, verified split is
returned. On random inputs the closed form alone is accurate to ~1e-11 m / rad.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from robot.constants import DOF, NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot._ik_kernels import STATE_NEAR, STATE_VERIFIED, drop_duplicates, ik_branches
from robot.ik_closed_form import BRANCHES, _geometry, within_limits, wrap_into_limits
from robot.ik_refine import newton_refine, pose_error
from robot.kinematics import eef_path

__all__ = [
    "BRANCHES",
    "POSTURE_Q7_SAMPLES",
    "POSTURE_WEIGHTS",
    "POSITION_TOLERANCE",
    "ROTATION_TOLERANCE",
    "check_poses",
    "collision_free_ik",
    "collision_free_ik_many",
    "collision_free_ik_solutions",
    "ik",
    "ik_batch",
    "pose_error",
    "posture_distance",
    "posture_ik_many",
    "q7_sweep",
    "ranked_ik",
]

#: A solution's FK must match the pose within these [m], [rad].
POSITION_TOLERANCE = 1e-6
ROTATION_TOLERANCE = 1e-5
#: Branches missing by less than this are refined by Newton steps; others are dropped [m], [rad].
_REFINE_POSITION = 1e-2
_REFINE_ROTATION = 1e-1
_DUPLICATE_TOL = 1e-9
#: Weights of the posture metric d(q, q_ref)² = Σ_j w_j (q_j − q_ref,j)²: the shoulder and elbow
#: joints (which move the whole arm) count fully, the wrist less, joint 7 (which only turns the
#: hand about its approach axis) least.
POSTURE_WEIGHTS = np.array([1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.25])
POSTURE_WEIGHTS.flags.writeable = False
#: Evenly spaced q7 values of the posture rule's sweep (≈ 5.5° apart over joint 7's range).
POSTURE_Q7_SAMPLES = 64


def check_poses(poses: np.ndarray, name: str = "pose") -> np.ndarray:
    """Validate T_gripper_in_base poses: returns (P, 4, 4) float64 (a (4, 4) input becomes P = 1).

    Raises:
        ValueError: wrong shape, NaN/inf, a bottom row other than (0, 0, 0, 1), or a 3×3 block
            that is not a rotation (|RᵀR − I| > 1e-6 or det < 0).
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4) or (P, 4, 4), got {np.shape(poses)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    bottom_ok = np.all(np.abs(arr[:, 3] - [0.0, 0.0, 0.0, 1.0]) <= 1e-9, axis=-1)
    if not bottom_ok.all():
        i = int(np.argmin(bottom_ok))
        raise ValueError(f"{name}[{i}] must have bottom row (0, 0, 0, 1), got {arr[i, 3].tolist()}")
    r = arr[:, :3, :3]
    ortho = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(r)
    bad = (ortho > 1e-6) | (det < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"{name}[{i}] rotation block is not a rotation matrix "
            f"(max |RᵀR − I| = {ortho[i]:.3g}, det = {det[i]:.3g})"
        )
    return arr


def _check_q7(q7: np.ndarray, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.asarray(q7, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"q7 must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("q7 contains NaN or inf")
    lo, hi = REAL_JOINT_LIMITS[6]
    if np.any((arr < lo) | (arr > hi)):
        bad = arr[(arr < lo) | (arr > hi)].ravel()[0]
        raise ValueError(f"q7 must lie within joint 7's limits [{lo}, {hi}] rad, got {bad!r}")
    return arr


def ik_batch(poses: np.ndarray, q7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every branch of the closed-form IK for a batch of poses and q7 values, FK-verified.

    Args:
        poses: T_gripper_in_base (`right_gripper`), shape (P, 4, 4).
        q7: redundancy parameter per pose [rad], shape (P, K), within joint 7's real limits.

    Returns:
        solutions (P, K, 8, 7) [rad] (NaN where invalid) and valid (P, K, 8) bool: a valid branch is
        within REAL_JOINT_LIMITS, reproduces the pose within 1e-6 m / 1e-5 rad and is not a
        duplicate of an earlier branch of the same (pose, q7). A refined branch may have moved q7
        by the Newton steps (by ≪ 1e-3 rad).

    Raises:
        ValueError: malformed poses or q7 (shape, NaN, not a rotation, q7 out of limits).
    """
    poses = check_poses(poses, "poses")
    p = poses.shape[0]
    q7 = np.asarray(q7, dtype=np.float64)
    if q7.ndim != 2 or q7.shape[0] != p:
        raise ValueError(f"q7 must have shape (P, K) = ({p}, K), got {q7.shape}")
    q7 = _check_q7(q7)
    k = q7.shape[1]
    flat_poses = np.repeat(poses, k, axis=0)  # (P·K, 4, 4)
    sols, state = _branches(flat_poses, q7.reshape(-1))  # (P·K, 8, 7), (P·K, 8)
    sols = sols.reshape(-1, DOF)
    state = state.reshape(-1)
    valid = state == STATE_VERIFIED
    fix = np.flatnonzero(state == STATE_NEAR)
    if fix.size:
        target = flat_poses[fix // BRANCHES]
        refined = wrap_into_limits(newton_refine(sols[fix], target))
        dp, dr = pose_error(refined, target)
        ok = (dp <= POSITION_TOLERANCE) & (dr <= ROTATION_TOLERANCE) & within_limits(refined)
        sols[fix] = refined
        valid[fix[ok]] = True
    sols = sols.reshape(p * k, BRANCHES, DOF)
    valid = valid.reshape(p * k, BRANCHES)
    drop_duplicates(sols, valid, _DUPLICATE_TOL)
    sols[~valid] = np.nan
    return sols.reshape(p, k, BRANCHES, DOF), valid.reshape(p, k, BRANCHES)


@lru_cache(maxsize=1)
def _kernel_constants() -> tuple:
    """The closed form's geometry and the FK path to `right_gripper`, as the kernel's arguments."""
    g = _geometry()
    path = eef_path()
    origins = np.ascontiguousarray(np.stack([origin for _, _, origin in path]))
    revolute = np.array([typ == "revolute" for _, typ, _ in path], dtype=np.bool_)
    lo = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 0])
    hi = np.ascontiguousarray(REAL_JOINT_LIMITS[:, 1])
    return (np.ascontiguousarray(g.c), np.ascontiguousarray(g.t), np.ascontiguousarray(g.tool_inv), g.shoulder,
            np.ascontiguousarray(g.a), g.q4_ab[0], g.q4_ab[1], g.q4_k0, g.psi, lo, hi, origins, revolute,
            POSITION_TOLERANCE, ROTATION_TOLERANCE, _REFINE_POSITION, _REFINE_ROTATION)


def _branches(poses: np.ndarray, q7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The closed-form branches of poses (N, 4, 4) at q7 (N,), wrapped into the limits, and their
    verdicts (N, 8) int8 (robot._ik_kernels: rejected, verified, near)."""
    n = poses.shape[0]
    sols = np.empty((n, BRANCHES, DOF))
    state = np.empty((n, BRANCHES), dtype=np.int8)
    ik_branches(np.ascontiguousarray(poses, dtype=np.float64), np.ascontiguousarray(q7, dtype=np.float64),
                *_kernel_constants(), sols, state)
    return sols, state


def ik(pose: np.ndarray, q7: np.ndarray | float) -> np.ndarray:
    """Every verified, in-limit IK solution of one `right_gripper` pose over the given q7 values.

    Args:
        pose: T_gripper_in_base, shape (4, 4).
        q7: joint-7 values [rad], scalar or shape (K,), within joint 7's real limits.

    Returns:
        (M, 7) [rad], ordered by q7 value then branch; M = 0 when the pose is unreachable.

    Raises:
        ValueError: malformed pose or q7.
    """
    if np.shape(pose) != (4, 4):
        raise ValueError(f"pose must have shape (4, 4), got {np.shape(pose)}")
    q7 = np.atleast_1d(np.asarray(q7, dtype=np.float64))
    if q7.ndim != 1:
        raise ValueError(f"q7 must be a scalar or have shape (K,), got {q7.shape}")
    sols, valid = ik_batch(np.asarray(pose)[None], q7[None])
    return sols[valid]


def _collision_mask(checker, q: np.ndarray) -> np.ndarray:
    """checker.in_collision(q (B, 7)) -> bool (B,), falling back to env | self collision."""
    if q.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    if hasattr(checker, "in_collision"):
        out = checker.in_collision(q)
    else:
        out = np.asarray(checker.env_collision(q)) | np.asarray(checker.self_collision(q))
    out = np.asarray(out, dtype=bool)
    if out.shape != (q.shape[0],):
        raise ValueError(f"checker.in_collision must return shape ({q.shape[0]},), got {out.shape}")
    return out


def _default_checker(obstacles):
    from robot.collision.ensemble import CollisionEnsemble

    return CollisionEnsemble(obstacles)


def _check_search_args(rng, **positive: int) -> None:
    for name, value in positive.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _shuffled_round(poses: np.ndarray, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One round: k q7 draws per pose, all branches, branch order permuted per draw.

    Returns solutions (P, k·8, 7) and valid (P, k·8) in (draw, permuted branch) order.
    """
    lo, hi = REAL_JOINT_LIMITS[6]
    p = poses.shape[0]
    q7 = rng.uniform(lo, hi, size=(p, k))
    order = np.argsort(rng.random((p, k, BRANCHES)), axis=-1)
    sols, valid = ik_batch(poses, q7)
    sols = np.take_along_axis(sols, order[..., None], axis=2).reshape(p, k * BRANCHES, DOF)
    valid = np.take_along_axis(valid, order, axis=2).reshape(p, k * BRANCHES)
    return sols, valid


def collision_free_ik_many(
    obstacles,
    poses: np.ndarray,
    rng: np.random.Generator,
    retries: int = 1000,
    checker=None,
    batch: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Collision-free IK for several poses at once (see :func:`collision_free_ik`).

    Each round draws `batch` q7 values uniformly within joint 7's real limits for every pose still
    unsolved, solves all branches, and checks the in-limit, verified ones in one checker call. A
    pose's answer is its first free solution in (draw, branch) order, the branch order being a
    random permutation per draw (so no elbow/shoulder branch is preferred). At most `retries` q7
    values are drawn per pose.

    Args:
        obstacles: the scene (robot.primitives.Obstacles); used only when `checker` is None.
        poses: T_gripper_in_base, (P, 4, 4) or (4, 4).
        rng: numpy Generator; the result is a deterministic function of its state.
        retries: q7 draws per pose, ≥ 1.
        checker: object with `in_collision(q (B, 7)) -> bool (B,)` (environment or self collision);
            default `robot.collision.ensemble.CollisionEnsemble(obstacles)`.
        batch: q7 draws per round, ≥ 1.

    Returns:
        configs (P, 7) [rad] (NaN where none was found) and found (P,) bool.
    """
    poses = check_poses(poses, "poses")
    _check_search_args(rng, retries=retries, batch=batch)
    if checker is None:
        checker = _default_checker(obstacles)
    p = poses.shape[0]
    configs = np.full((p, DOF), np.nan)
    found = np.zeros(p, dtype=bool)
    drawn = 0
    while drawn < retries and not found.all():
        k = min(batch, retries - drawn)
        drawn += k
        todo = np.flatnonzero(~found)
        sols, valid = _shuffled_round(poses[todo], k, rng)
        pi, si = np.nonzero(valid)
        free = np.zeros_like(valid)
        free[pi, si] = ~_collision_mask(checker, sols[pi, si])
        hit = free.any(axis=1)
        first = np.argmax(free, axis=1)
        configs[todo[hit]] = sols[hit, first[hit]]
        found[todo[hit]] = True
    return configs, found


def collision_free_ik(
    obstacles,
    pose: np.ndarray,
    rng: np.random.Generator,
    retries: int = 1000,
    checker=None,
    batch: int = 64,
) -> np.ndarray | None:
    """First in-limit IK solution free of environment and self collision, over random q7 draws.

    Args:
        obstacles: the scene (robot.primitives.Obstacles); used only when `checker` is None.
        pose: T_gripper_in_base, (4, 4).
        rng: numpy Generator (deterministic given its state).
        retries: at most this many q7 draws, uniform within joint 7's real limits.
        checker: object with `in_collision(q (B, 7)) -> bool (B,)`; default
            `robot.collision.ensemble.CollisionEnsemble(obstacles)`.
        batch: q7 values drawn and solved per round (vectorised).

    Returns:
        (7,) [rad], or None when no collision-free solution was found.
    """
    if np.shape(pose) != (4, 4):
        raise ValueError(f"pose must have shape (4, 4), got {np.shape(pose)}")
    configs, found = collision_free_ik_many(obstacles, pose, rng, retries=retries, checker=checker, batch=batch)
    return configs[0].copy() if found[0] else None


def collision_free_ik_solutions(
    obstacles,
    pose: np.ndarray,
    rng: np.random.Generator,
    count: int,
    retries: int = 1000,
    checker=None,
    batch: int = 64,
    min_distance: float = 1e-3,
) -> np.ndarray:
    """Up to `count` distinct collision-free IK solutions of one pose (e.g. a planner's goal set).

    Rounds of `batch` random q7 draws as in :func:`collision_free_ik`; free solutions are kept in
    (draw, permuted branch) order, skipping any within `min_distance` (max-norm, rad) of one already
    kept, until `count` are kept or `retries` q7 values were drawn.

    Args:
        obstacles: the scene; used only when `checker` is None.
        pose: T_gripper_in_base, (4, 4).
        rng: numpy Generator (deterministic given its state).
        count: how many solutions are wanted, ≥ 1.
        retries: at most this many q7 draws.
        checker: object with `in_collision(q (B, 7)) -> bool (B,)`; default CollisionEnsemble.
        batch: q7 values drawn and solved per round.
        min_distance: solutions closer than this to a kept one are skipped [rad].

    Returns:
        (M, 7) [rad], M ≤ count (M = 0 when none was found).
    """
    if np.shape(pose) != (4, 4):
        raise ValueError(f"pose must have shape (4, 4), got {np.shape(pose)}")
    poses = check_poses(pose, "pose")
    _check_search_args(rng, count=count, retries=retries, batch=batch)
    if checker is None:
        checker = _default_checker(obstacles)
    kept = np.zeros((0, DOF))
    drawn = 0
    while drawn < retries and len(kept) < count:
        k = min(batch, retries - drawn)
        drawn += k
        sols, valid = _shuffled_round(poses, k, rng)
        cand = sols[0][valid[0]]
        cand = cand[~_collision_mask(checker, cand)]
        if len(kept):
            cand = cand[np.abs(cand[:, None] - kept[None]).max(-1).min(-1) >= min_distance]
        while len(cand) and len(kept) < count:  # ≤ count iterations: keep the first, drop its near copies
            kept = np.vstack([kept, cand[0]])
            cand = cand[1:][np.abs(cand[1:] - cand[0]).max(-1) >= min_distance]
    return kept


# ---- the posture rule ------------------------------------------------------------------------------
def posture_distance(q: np.ndarray, reference: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted joint distance sqrt(Σ_j w_j (q_j − ref_j)²) [rad] of configurations (..., 7) to a
    reference (7,) or (..., 7); weights (7,) default :data:`POSTURE_WEIGHTS`."""
    w = POSTURE_WEIGHTS if weights is None else np.asarray(weights, dtype=np.float64)
    d = np.asarray(q, dtype=np.float64) - np.asarray(reference, dtype=np.float64)
    return np.sqrt(np.sum(w * d * d, axis=-1))


def q7_sweep(samples: int = POSTURE_Q7_SAMPLES, extra: np.ndarray | float | None = None) -> np.ndarray:
    """`samples` evenly spaced q7 values [rad] strictly inside joint 7's real limits (1e-6 rad in),
    followed by `extra` (clipped to the same range), shape (samples + len(extra),)."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    lo, hi = REAL_JOINT_LIMITS[6]
    eps = 1e-6
    q7 = np.linspace(lo + eps, hi - eps, int(samples))
    if extra is not None:
        q7 = np.concatenate([q7, np.clip(np.atleast_1d(np.asarray(extra, dtype=np.float64)), lo + eps, hi - eps)])
    return q7


def ranked_ik(
    poses: np.ndarray,
    reference: np.ndarray,
    q7_samples: int = POSTURE_Q7_SAMPLES,
    weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Every verified IK solution of one or more poses over the q7 sweep, nearest `reference` first.

    The sweep is :func:`q7_sweep` (`q7_samples`) plus the reference's own q7; solutions of all the
    poses (e.g. a grasp and its symmetric twin) are pooled and sorted (stably) by
    :func:`posture_distance` to `reference`.

    Args:
        poses: T_gripper_in_base, (4, 4) or (P, 4, 4).
        reference: (7,) [rad], e.g. the start configuration or NEUTRAL_CONFIG.
        q7_samples: evenly spaced q7 values, ≥ 2.
        weights: (7,) posture weights (default :data:`POSTURE_WEIGHTS`).

    Returns:
        solutions (M, 7) [rad] sorted by distance and the index (M,) of the pose each one reaches.
    """
    poses = check_poses(poses, "poses")
    reference = np.asarray(reference, dtype=np.float64).reshape(DOF)
    q7 = q7_sweep(q7_samples, reference[6])
    sols, valid = ik_batch(poses, np.broadcast_to(q7, (poses.shape[0], q7.size)))
    which = np.broadcast_to(np.arange(poses.shape[0])[:, None, None], valid.shape)[valid]
    cand = sols[valid]
    order = np.argsort(posture_distance(cand, reference, weights), kind="stable")
    return cand[order], which[order]


def posture_ik_many(
    obstacles,
    poses: np.ndarray,
    reference: np.ndarray | None = None,
    checker=None,
    q7_samples: int = POSTURE_Q7_SAMPLES,
    weights: np.ndarray | None = None,
    chunk: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """The posture rule: per pose, the collision-free IK solution nearest `reference`.

    Every branch of the closed-form IK over a dense, even q7 sweep (:func:`q7_sweep`, plus the
    reference's own q7) is ranked by the weighted joint distance :func:`posture_distance` to the
    reference; the candidates are collision-checked in that order, `chunk` per pose and round,
    and each pose gets its first free one. No randomness: the answer is a function of the pose,
    the reference and the checker.

    Args:
        obstacles: the scene (robot.primitives.Obstacles); used only when `checker` is None.
        poses: T_gripper_in_base, (P, 4, 4) or (4, 4).
        reference: (7,) or (P, 7) [rad] nominal posture (default NEUTRAL_CONFIG).
        checker: object with `in_collision(q (B, 7)) -> bool (B,)`; default CollisionEnsemble.
        q7_samples: evenly spaced q7 values of the sweep, ≥ 2.
        weights: (7,) posture weights (default :data:`POSTURE_WEIGHTS`).
        chunk: candidates checked per pose and round, ≥ 1.

    Returns:
        configs (P, 7) [rad] (NaN where none is free) and found (P,) bool.
    """
    poses = check_poses(poses, "poses")
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
    if checker is None:
        checker = _default_checker(obstacles)
    p = poses.shape[0]
    ref = np.broadcast_to(np.asarray(NEUTRAL_CONFIG if reference is None else reference, dtype=np.float64), (p, DOF))
    q7 = np.concatenate([np.broadcast_to(q7_sweep(q7_samples), (p, int(q7_samples))),
                         np.clip(ref[:, 6:7], *(REAL_JOINT_LIMITS[6] + [1e-6, -1e-6]))], axis=1)
    sols, valid = ik_batch(poses, q7)
    sols = sols.reshape(p, -1, DOF)
    valid = valid.reshape(p, -1)
    # distances of the valid branches only (the rest rank last, at inf); blocks of the ranking are
    # gathered as the checks reach them (most poses are settled by their first block)
    rows, cols = np.nonzero(valid)
    dist = np.full(valid.shape, np.inf)
    dist[rows, cols] = posture_distance(sols[rows, cols], ref[rows], weights)
    order = np.argsort(dist, axis=1, kind="stable")
    ranked = np.take_along_axis(valid, order, axis=1)
    configs = np.full((p, DOF), np.nan)
    found = np.zeros(p, dtype=bool)
    for r in range(0, sols.shape[1], chunk):
        todo = np.flatnonzero(~found & ranked[:, r])
        if todo.size == 0:
            break
        block, ok = sols[todo[:, None], order[todo, r:r + chunk]], ranked[todo, r:r + chunk]
        free = np.zeros_like(ok)
        free[ok] = ~_collision_mask(checker, block[ok])
        hit = free.any(axis=1)
        first = np.argmax(free, axis=1)
        configs[todo[hit]] = block[hit, first[hit]]
        found[todo[hit]] = True
    return configs, found
