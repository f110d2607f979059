"""Closed-form inverse kinematics of the Panda's `right_gripper`, with q7 as the redundancy parameter.

The approach is the geometric one of He & Liu (2021) for the Panda, re-derived here from the joint
origins of the URDF (nothing below is a typed-in DH table: every offset is read from
:func:`robot.urdf.joints`, and the structural facts the derivation relies on are asserted when the
constants are built).

Frames and notation
-------------------
Joint i (1..7) moves frame i relative to frame i−1 as ``T_i_in_(i-1) = [C_i | t_i] · Rz(q_i)``,
with ``C_i`` (3×3) and ``t_i`` (3,) the URDF origin of `panda_joint{i}`. ``O_i`` is the origin of
frame i (a point on joint axis i), ``R_i`` its rotation in the base frame (panda_link0). The tool
is ``T_gripper_in_7 = origin(panda_joint8) · translate(z 0.1) · Rz(3π/4)``.

The URDF gives ``t_2 = 0`` (``O_1 = O_2``: the shoulder point, fixed at ``t_1``) and ``t_6 = 0``
(``O_5 = O_6``: the wrist point), and ``C_3ᵀ t_3`` lies on z (``O_2`` is seen from frame 3 at a point
that does not depend on q3).

Steps (per pose, per q7, vectorised over both)
----------------------------------------------
1. **Frame 6 from q7.** ``T_6 = T_gripper · T_gripper_in_7⁻¹ · Rz(−q7) · [C_7|t_7]⁻¹``. This fixes
   the wrist point ``O_6 = O_5`` and ``R_6``.
2. **q4 from the elbow triangle.** In frame 4 the shoulder is ``O_2 = Rz(−q4) a`` with
   ``a = C_4ᵀ(−C_3ᵀ t_3 − t_4)`` and the wrist is ``O_5 = t_5``; so
   ``|O_2 − O_5|² = |a|² + |t_5|² − 2 t_5 · Rz(−q4) a``, i.e. ``A cos q4 + B sin q4 = K`` with
   ``K`` from the known distance ``|O_2 − O_6|``: two roots ``q4 = atan2(B, A) ± acos(K / √(A²+B²))``.
3. **q6 from the shoulder seen in frame 5.** In frame 5 the shoulder is
   ``Rz(−q5) v`` with ``v = C_5ᵀ(Rz(−q4) a − t_5)``: its z-component ``v_z`` does not depend on q5.
   From frame 6 it is ``w = C_6 Rz(q6) p`` with ``p = R_6ᵀ(O_2 − O_6)`` known, so ``w_z(q6) = v_z`` is
   again ``A cos q6 + B sin q6 = K``: two roots.
4. **q5 from the same vector**: ``Rz(−q5) v = w`` in the xy-plane, ``q5 = atan2(v_y, v_x) − atan2(w_y, w_x)``
   (singular when the shoulder lies on joint axis 5, ``v_xy = 0``).
5. **q1, q2, q3 from the remaining rotation.** ``R_3 = R_6 (C_4 Rz(q4) C_5 Rz(q5) C_6 Rz(q6))ᵀ`` and
   ``C_1ᵀ R_3 = Rz(q1) C_2 Rz(q2) C_3 Rz(q3)``; with ``C_2 C_3 = I`` the middle factor is a rotation
   about ``n = C_2 ẑ`` (the URDF's y axis), so this is a ZYZ Euler decomposition with the two
   shoulder branches (q2, −q2 with q1 + π, q3 + π). At ``sin q2 = 0`` only q1 + q3 is defined; it is
   split evenly (q1 = q3 + 2ψ, both within ±π/2); below sin q2 = 1e-7 that split is used too.

Two roots each for q4, q6 and the shoulder give the 8 branches, indexed ``4·i4 + 2·i6 + i_shoulder``.
Every angle is wrapped into ``[lower, lower + 2π)`` of its real limit (joint 6 spans more than π above
zero) and the branch is kept only when it is within :data:`robot.constants.REAL_JOINT_LIMITS`.

Verification: FK of each kept branch must reproduce the pose within 1e-6 m and 1e-5 rad. A branch
that misses by less than a coarse bound (1 cm / 0.1 rad; near singularities the closed form loses
digits) gets a few damped least-squares Newton steps on all seven joints
(:func:`robot.kinematics.eef_jacobian`); it is kept if it then passes the check and the limits, else
dropped. Branches that coincide (within 1e-9 rad, e.g. a double root at a workspace boundary) are
reported once.

Accuracy (tests/robot/test_ik.py; 100,000 random in-limit configurations, IK at their own q7): every
pose is reached, and the original configuration is among the solutions (to 1e-6 rad) for all but
0.002 %: those have q5 ≈ ±π/2, where the two q6 roots merge and ``acos`` near ±1 keeps only half the
digits; the returned solution there is ~1e-6 rad from the original and still passes the FK check.
Near the shoulder singularity (sin q2 → 0) q1 and q3 are ill-defined individually; a different but
verified split is returned.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot.constants import DOF, REAL_JOINT_LIMITS, RIGHT_GRIPPER_OFFSET_Z, RIGHT_GRIPPER_YAW
from robot.kinematics import eef_jacobian, eef_pose
from robot.transforms import invert, make_pose, rot_z
from robot.urdf import joints as urdf_joints

__all__ = [
    "BRANCHES",
    "POSITION_TOLERANCE",
    "ROTATION_TOLERANCE",
    "check_poses",
    "collision_free_ik",
    "collision_free_ik_many",
    "ik",
    "ik_batch",
    "pose_error",
]

#: Number of closed-form branches per (pose, q7): 2 (q4) × 2 (q6) × 2 (shoulder).
BRANCHES = 8
#: A solution's FK must match the pose within these [m], [rad].
POSITION_TOLERANCE = 1e-6
ROTATION_TOLERANCE = 1e-5
#: Branches missing by less than this are refined by Newton steps; others are dropped [m], [rad].
_REFINE_POSITION = 1e-2
_REFINE_ROTATION = 1e-1
_NEWTON_STEPS = 6
_NEWTON_DAMPING = 1e-6
_DUPLICATE_TOL = 1e-9
_LIMIT_SNAP = 1e-9
_SHOULDER_SINGULAR = 1e-7
_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class _Geometry:
    """Constants of the derivation, all computed from the URDF joint origins."""

    c: np.ndarray  # (7, 3, 3) C_i, rotation of the origin of joint i+1
    t: np.ndarray  # (7, 3) t_i
    tool_inv: np.ndarray  # (4, 4) T_gripper_in_7⁻¹
    shoulder: np.ndarray  # (3,) O_2 in the base frame
    a: np.ndarray  # (3,) shoulder in frame 4 before Rz(−q4)
    q4_ab: tuple[float, float]  # A, B of A cos q4 + B sin q4 = K
    q4_k0: float  # K = q4_k0 − d²/2
    psi: float  # n = C_2 ẑ = Rz(psi) ŷ


@lru_cache(maxsize=1)
def _geometry() -> _Geometry:
    by_name = {j.name: j for j in urdf_joints()}
    arm = [by_name[f"panda_joint{i}"] for i in range(1, DOF + 1)]
    if any(j.type != "revolute" or not np.allclose(j.axis, [0.0, 0.0, 1.0]) for j in arm):
        raise RuntimeError("Internal error: URDF arm joints are not revolute about their z axis")
    c = np.stack([j.origin[:3, :3] for j in arm])
    t = np.stack([j.origin[:3, 3] for j in arm])
    flange = by_name["panda_joint8"].origin
    tool = flange @ make_pose(rot_z(RIGHT_GRIPPER_YAW), np.array([0.0, 0.0, RIGHT_GRIPPER_OFFSET_Z]))
    # Structural facts the closed form relies on (see the module docstring).
    o2_in_3 = -c[2].T @ t[2]
    n = c[1][:, 2]
    if not (
        np.allclose(t[1], 0.0, atol=1e-9)
        and np.allclose(t[5], 0.0, atol=1e-9)
        and np.allclose(o2_in_3[:2], 0.0, atol=1e-9)
        and np.allclose(c[1] @ c[2], np.eye(3), atol=1e-9)
        and abs(n[2]) < 1e-9
    ):
        raise RuntimeError("Internal error: the URDF chain does not have the Panda's structure")
    a = c[3].T @ (o2_in_3 - t[3])
    t5 = t[4]
    q4_a = t5[0] * a[0] + t5[1] * a[1]
    q4_b = t5[0] * a[1] - t5[1] * a[0]
    q4_k0 = 0.5 * (a @ a + t5 @ t5) - t5[2] * a[2]
    psi = float(np.arctan2(n[1], n[0]) - np.pi / 2)
    return _Geometry(c, t, invert(tool), t[0].copy(), a, (float(q4_a), float(q4_b)), float(q4_k0), psi)


def _rz(q: np.ndarray) -> np.ndarray:
    """Rz of an array of angles (...,) -> (..., 3, 3)."""
    return rot_z(q)


def _two_roots(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roots of a cos x + b sin x = k, stacked on a new last axis of size 2; NaN where none.

    A ratio |k| / √(a²+b²) up to 1 + 1e-9 is clipped to 1 (a double root at a workspace boundary).
    """
    r = np.hypot(a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = k / r
    ok = np.abs(ratio) <= 1.0 + 1e-9
    delta = np.arccos(np.clip(ratio, -1.0, 1.0))
    phi = np.arctan2(b, a)
    roots = np.stack([phi + delta, phi - delta], axis=-1)
    return np.where(ok[..., None], roots, np.nan), ok


def _wrap_into_limits(q: np.ndarray) -> np.ndarray:
    """Wrap angles (..., 7) into [lower, lower + 2π) of the real limits (NaN stays NaN).

    An angle within 1e-9 rad outside a limit (rounding of a configuration that sits on the limit)
    is clamped onto it; the FK check that follows covers the change.
    """
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    w = q - _TWO_PI * np.floor((q - lo + _LIMIT_SNAP) / _TWO_PI)
    return np.clip(w, lo, np.where(w <= hi + _LIMIT_SNAP, hi, np.inf))


def _within_limits(q: np.ndarray) -> np.ndarray:
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    with np.errstate(invalid="ignore"):
        return np.all((q >= lo) & (q <= hi), axis=-1)


def _closed_form(poses: np.ndarray, q7: np.ndarray) -> np.ndarray:
    """Closed-form branches, no checks: poses (N, 4, 4), q7 (N,) -> (N, 8, 7) with NaN where undefined."""
    g = _geometry()
    c, t = g.c, g.t
    n = poses.shape[0]
    # 1. Frame 6 from q7: T_6 = T_g · T_g_in_7⁻¹ · Rz(−q7) · [C_7|t_7]⁻¹.
    t7 = poses @ g.tool_inv
    r7 = t7[:, :3, :3]
    r6 = r7 @ np.swapaxes(_rz(q7), -1, -2) @ c[6].T  # (N, 3, 3)
    o6 = t7[:, :3, 3] - np.einsum("nij,j->ni", r6, t[6])
    d = g.shoulder - o6  # O_2 − O_6 in the base frame, (N, 3)
    # 2. q4: A cos q4 + B sin q4 = q4_k0 − |d|²/2.
    k4 = g.q4_k0 - 0.5 * np.einsum("ni,ni->n", d, d)
    q4, _ = _two_roots(np.full(n, g.q4_ab[0]), np.full(n, g.q4_ab[1]), k4)  # (N, 2)
    # 3. q6: w_z(q6) = v_z.
    ca, sa = np.cos(q4), np.sin(q4)
    a = g.a
    o2_4 = np.stack([a[0] * ca + a[1] * sa, -a[0] * sa + a[1] * ca, np.broadcast_to(a[2], ca.shape)], -1)
    v = np.einsum("ji,nbj->nbi", c[4], o2_4 - t[4])  # C_5ᵀ(O_2_in_4 − t_5), (N, 2, 3)
    p = np.einsum("nji,nj->ni", r6, d)  # R_6ᵀ(O_2 − O_6), (N, 3)
    row = c[5][2]
    a6 = row[0] * p[:, 0] + row[1] * p[:, 1]
    b6 = row[1] * p[:, 0] - row[0] * p[:, 1]
    k6 = v[..., 2] - (row[2] * p[:, 2])[:, None]  # (N, 2)
    q6, _ = _two_roots(a6[:, None], b6[:, None], k6)  # (N, 2 [q4], 2 [q6])
    # 4. q5 from w = C_6 Rz(q6) p = Rz(−q5) v in the xy-plane.
    c6, s6 = np.cos(q6), np.sin(q6)
    rp = np.stack([c6 * p[:, 0, None, None] - s6 * p[:, 1, None, None], s6 * p[:, 0, None, None] + c6 * p[:, 1, None, None], np.broadcast_to(p[:, 2, None, None], c6.shape)], -1)
    w = np.einsum("ij,nabj->nabi", c[5], rp)  # (N, 2, 2, 3)
    q5 = np.arctan2(v[:, :, None, 1], v[:, :, None, 0]) - np.arctan2(w[..., 1], w[..., 0])
    # 5. Shoulder: M = C_1ᵀ R_6 (C_4 Rz(q4) C_5 Rz(q5) C_6 Rz(q6))ᵀ = Rz(q1) Rot(n, q2) Rz(q3).
    q4b = np.broadcast_to(q4[:, :, None], q6.shape)
    r36 = c[3] @ _rz(q4b) @ c[4] @ _rz(q5) @ c[5] @ _rz(q6)  # R_3ᵀ R_6, (N, 2, 2, 3, 3)
    m = c[0].T @ r6[:, None, None] @ np.swapaxes(r36, -1, -2)
    # Rz(q1) Rz(ψ) Ry(q2) Rz(−ψ) Rz(q3): ZYZ angles α = q1 + ψ, β = q2, γ = q3 − ψ.
    sb = np.hypot(m[..., 0, 2], m[..., 1, 2])
    beta = np.arctan2(sb, m[..., 2, 2])
    alpha = np.arctan2(m[..., 1, 2], m[..., 0, 2])
    gamma = np.arctan2(m[..., 2, 1], -m[..., 2, 0])
    singular = sb < _SHOULDER_SINGULAR
    # At sin q2 = 0 only α + γ is defined: split it evenly, which keeps q1 and q3 within ±π/2
    # (near it, α and γ alone are noise; the split is off by O(sin q2) and Newton refines it).
    half = 0.5 * np.arctan2(m[..., 1, 0], m[..., 0, 0])
    alpha = np.where(singular, half, alpha)
    gamma = np.where(singular, half, gamma)
    q1 = np.stack([alpha, alpha + np.pi], -1) - g.psi
    q2 = np.stack([beta, -beta], -1)
    q3 = np.stack([gamma, gamma + np.pi], -1) + g.psi
    # In the singular case both shoulder branches are the same (q2 = ±0): one is reported.
    q3 = np.where(singular[..., None], np.stack([gamma, gamma], -1) + g.psi, q3)
    q1 = np.where(singular[..., None], np.stack([alpha, alpha], -1) - g.psi, q1)
    shape = (n, 2, 2, 2)
    out = np.stack(
        [
            q1,
            q2,
            q3,
            np.broadcast_to(q4[:, :, None, None], shape),
            np.broadcast_to(q5[..., None], shape),
            np.broadcast_to(q6[..., None], shape),
            np.broadcast_to(q7[:, None, None, None], shape),
        ],
        -1,
    )
    return out.reshape(n, BRANCHES, DOF)


def pose_error(q: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] error of FK(q) against target poses.

    Args:
        q: (B, 7) [rad], finite.
        poses: T_gripper_in_base targets, (B, 4, 4).

    Returns:
        (position error (B,), geodesic rotation error (B,)).
    """
    fk_pose = eef_pose(q)
    dp = np.linalg.norm(fk_pose[:, :3, 3] - poses[:, :3, 3], axis=-1)
    tr = np.einsum("bij,bij->b", fk_pose[:, :3, :3], poses[:, :3, :3])
    # arccos loses precision near 0; the chord form is exact to rounding there.
    chord = np.linalg.norm(fk_pose[:, :3, :3] - poses[:, :3, :3], axis=(-2, -1))
    small = chord < 1e-3
    ang = np.where(small, 2.0 * np.arcsin(np.clip(chord / (2.0 * np.sqrt(2.0)), 0.0, 1.0)), np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    return dp, ang


def _rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (B, 3) of rotations (B, 3, 3) with angle < π."""
    vee = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1)
    s = 0.5 * np.linalg.norm(vee, axis=-1)
    cth = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    ang = np.arctan2(s, cth)
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(s > 1e-12, ang / np.where(s > 1e-12, s, 1.0), 1.0)
    return 0.5 * vee * factor[:, None]


def _newton(q: np.ndarray, poses: np.ndarray, steps: int = _NEWTON_STEPS) -> np.ndarray:
    """Damped least-squares steps towards the poses: q (B, 7), poses (B, 4, 4) -> refined q (B, 7)."""
    q = q.copy()
    eye = np.eye(6)
    for _ in range(steps):  # a fixed, small number of steps, each over the whole batch
        cur = eef_pose(q)
        e = np.concatenate(
            [poses[:, :3, 3] - cur[:, :3, 3], _rotation_log(poses[:, :3, :3] @ np.swapaxes(cur[:, :3, :3], -1, -2))], -1
        )
        jac = eef_jacobian(q)
        jjt = jac @ np.swapaxes(jac, -1, -2) + _NEWTON_DAMPING * eye
        q += np.einsum("bji,bj->bi", jac, np.linalg.solve(jjt, e[..., None])[..., 0])
    return q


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
    if not np.allclose(arr[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name} must have bottom row (0, 0, 0, 1), got {arr[:, 3][~np.all(np.isclose(arr[:, 3], [0, 0, 0, 1]), -1)][0]}")
    r = arr[:, :3, :3]
    ortho = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(r)
    bad = (ortho > 1e-6) | (det < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"{name}[{i}] rotation block is not a rotation matrix (max |RᵀR − I| = {ortho[i]:.3g}, det = {det[i]:.3g})"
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
    sols = _wrap_into_limits(_closed_form(flat_poses, q7.reshape(-1)))  # (P·K, 8, 7)
    sols = sols.reshape(-1, DOF)
    valid = _within_limits(sols)
    idx = np.flatnonzero(valid)
    if idx.size:
        target = flat_poses[idx // BRANCHES]
        dp, dr = pose_error(sols[idx], target)
        good = (dp <= POSITION_TOLERANCE) & (dr <= ROTATION_TOLERANCE)
        near = ~good & (dp < _REFINE_POSITION) & (dr < _REFINE_ROTATION)
        valid[idx[~good]] = False
        fix = idx[near]
        if fix.size:
            refined = _wrap_into_limits(_newton(sols[fix], target[near]))
            dp, dr = pose_error(refined, target[near])
            ok = (dp <= POSITION_TOLERANCE) & (dr <= ROTATION_TOLERANCE) & _within_limits(refined)
            sols[fix] = refined
            valid[fix[ok]] = True
    sols = sols.reshape(p * k, BRANCHES, DOF)
    valid = valid.reshape(p * k, BRANCHES)
    _drop_duplicates(sols, valid)
    sols[~valid] = np.nan
    return sols.reshape(p, k, BRANCHES, DOF), valid.reshape(p, k, BRANCHES)


def _drop_duplicates(sols: np.ndarray, valid: np.ndarray) -> None:
    """Invalidate, in place, branches equal to an earlier valid branch: sols (N, 8, 7), valid (N, 8)."""
    rows = np.flatnonzero(valid.sum(axis=1) >= 2)
    if rows.size == 0:
        return
    s, v = sols[rows], valid[rows]
    later, earlier = np.tril_indices(BRANCHES, k=-1)  # the 28 pairs (i, j) with j < i
    with np.errstate(invalid="ignore"):
        same = np.abs(s[:, later] - s[:, earlier]).max(-1) < _DUPLICATE_TOL  # (R, 28)
    same &= v[:, later] & v[:, earlier]
    if same.any():
        r, pair = np.nonzero(same)
        valid[rows[r], later[pair]] = False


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
    if not isinstance(retries, (int, np.integer)) or retries < 1:
        raise ValueError(f"retries must be a positive integer, got {retries!r}")
    if not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if checker is None:
        checker = _default_checker(obstacles)
    p = poses.shape[0]
    configs = np.full((p, DOF), np.nan)
    found = np.zeros(p, dtype=bool)
    lo, hi = REAL_JOINT_LIMITS[6]
    drawn = 0
    while drawn < retries and not found.all():
        k = min(batch, retries - drawn)
        drawn += k
        todo = np.flatnonzero(~found)
        q7 = rng.uniform(lo, hi, size=(todo.size, k))
        order = np.argsort(rng.random((todo.size, k, BRANCHES)), axis=-1)
        sols, valid = ik_batch(poses[todo], q7)
        sols = np.take_along_axis(sols, order[..., None], axis=2).reshape(todo.size, k * BRANCHES, DOF)
        valid = np.take_along_axis(valid, order, axis=2).reshape(todo.size, k * BRANCHES)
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
