"""Closed-form branches of the inverse kinematics of the Panda's `right_gripper`, with q7 as the redundancy parameter.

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
   split evenly (q1 + ψ = q3 − ψ, within ±π/2 for the Panda's ψ = 0); below sin q2 = 1e-7 that
   split is used with q2 = 0.

Two roots each for q4, q6 and the shoulder give the 8 branches, indexed ``4·i4 + 2·i6 + i_shoulder``.
Every angle is wrapped into ``[lower, lower + 2π)`` of its real limit (joint 6 spans more than π above
zero) and the branch is kept only when it is within :data:`robot.constants.REAL_JOINT_LIMITS`.

The FK check, refinement and duplicate removal are in :func:`robot.ik.ik_batch`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot.constants import DOF, REAL_JOINT_LIMITS, RIGHT_GRIPPER_OFFSET_Z, RIGHT_GRIPPER_YAW
from robot.transforms import invert, make_pose, rot_z
from robot.urdf import joints as urdf_joints

__all__ = ["BRANCHES", "closed_form", "within_limits", "wrap_into_limits"]

#: Number of closed-form branches per (pose, q7): 2 (q4) × 2 (q6) × 2 (shoulder).
BRANCHES = 8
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


def wrap_into_limits(q: np.ndarray) -> np.ndarray:
    """Wrap angles (..., 7) into [lower, lower + 2π) of the real limits (NaN stays NaN).

    An angle within 1e-9 rad outside a limit (rounding of a configuration that sits on the limit)
    is clamped onto it; the FK check that follows covers the change.
    """
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    w = q - _TWO_PI * np.floor((q - lo + _LIMIT_SNAP) / _TWO_PI)
    return np.clip(w, lo, np.where(w <= hi + _LIMIT_SNAP, hi, np.inf))


def within_limits(q: np.ndarray) -> np.ndarray:
    """(..., 7) -> (...,) bool: every joint within REAL_JOINT_LIMITS (NaN counts as outside)."""
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    with np.errstate(invalid="ignore"):
        return np.all((q >= lo) & (q <= hi), axis=-1)


def _frame6(g, poses: np.ndarray, q7: np.ndarray):
    """Step 1, frame 6 from q7: T_6 = T_g · T_g_in_7⁻¹ · Rz(−q7) · [C_7|t_7]⁻¹.

    Returns:
        (R_6 (N, 3, 3), d = O_2 − O_6 in the base frame (N, 3)).
    """
    c, t = g.c, g.t
    t7 = poses @ g.tool_inv
    r7 = t7[:, :3, :3]
    r6 = r7 @ np.swapaxes(rot_z(q7), -1, -2) @ c[6].T  # (N, 3, 3)
    o6 = t7[:, :3, 3] - np.einsum("nij,j->ni", r6, t[6])
    return r6, g.shoulder - o6


def _elbow_and_wrist(g, r6: np.ndarray, d: np.ndarray):
    """Steps 2–4: q4 (N, 2), q6 (N, 2, 2) and q5 (N, 2, 2) [rad] from R_6 and d (see _frame6)."""
    c, t = g.c, g.t
    n = r6.shape[0]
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
    px, py, pz = (p[:, i, None, None] for i in range(3))
    rp = np.stack([c6 * px - s6 * py, s6 * px + c6 * py, np.broadcast_to(pz, c6.shape)], -1)  # Rz(q6) p
    w = np.einsum("ij,nabj->nabi", c[5], rp)  # (N, 2, 2, 3)
    q5 = np.arctan2(v[:, :, None, 1], v[:, :, None, 0]) - np.arctan2(w[..., 1], w[..., 0])
    return q4, q5, q6


def _shoulder(g, r6: np.ndarray, q4: np.ndarray, q5: np.ndarray, q6: np.ndarray):
    """Step 5, the shoulder: M = C_1ᵀ R_6 (C_4 Rz(q4) C_5 Rz(q5) C_6 Rz(q6))ᵀ = Rz(q1) Rot(n, q2) Rz(q3)
    -> q1, q2, q3, each (N, 2, 2, 2) [rad] (the last axis: the two shoulder branches)."""
    c = g.c
    q4b = np.broadcast_to(q4[:, :, None], q6.shape)
    r36 = c[3] @ rot_z(q4b) @ c[4] @ rot_z(q5) @ c[5] @ rot_z(q6)  # R_3ᵀ R_6, (N, 2, 2, 3, 3)
    m = c[0].T @ r6[:, None, None] @ np.swapaxes(r36, -1, -2)
    # Rz(q1) Rz(ψ) Ry(q2) Rz(−ψ) Rz(q3): ZYZ angles α = q1 + ψ, β = q2, γ = q3 − ψ.
    sb = np.hypot(m[..., 0, 2], m[..., 1, 2])
    beta = np.arctan2(sb, m[..., 2, 2])
    alpha = np.arctan2(m[..., 1, 2], m[..., 0, 2])
    gamma = np.arctan2(m[..., 2, 1], -m[..., 2, 0])
    singular = sb < _SHOULDER_SINGULAR
    # At sin q2 = 0 only α + γ is defined: split it evenly, which keeps q1 and q3 within ±π/2
    # (near it, α and γ alone are noise; the split is off by O(sin q2) < 1e-7).
    half = 0.5 * np.arctan2(m[..., 1, 0], m[..., 0, 0])
    alpha = np.where(singular, half, alpha)
    gamma = np.where(singular, half, gamma)
    beta = np.where(singular, 0.0, beta)  # off by < 1e-7 rad, far inside the FK tolerance
    q1 = np.stack([alpha, alpha + np.pi], -1) - g.psi
    q2 = np.stack([beta, -beta], -1)
    q3 = np.stack([gamma, gamma + np.pi], -1) + g.psi
    # In the singular case both shoulder branches are the same configuration: one is reported.
    q3 = np.where(singular[..., None], np.stack([gamma, gamma], -1) + g.psi, q3)
    q1 = np.where(singular[..., None], np.stack([alpha, alpha], -1) - g.psi, q1)
    return q1, q2, q3


def closed_form(poses: np.ndarray, q7: np.ndarray) -> np.ndarray:
    """Closed-form branches, unchecked and not wrapped into the limits.

    Args:
        poses: T_gripper_in_base, (N, 4, 4), already validated.
        q7: (N,) [rad].

    Returns:
        (N, 8, 7) [rad], NaN in the branches whose roots do not exist (pose out of reach).
    """
    g = _geometry()
    n = poses.shape[0]
    r6, d = _frame6(g, poses, q7)
    q4, q5, q6 = _elbow_and_wrist(g, r6, d)
    q1, q2, q3 = _shoulder(g, r6, q4, q5, q6)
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
