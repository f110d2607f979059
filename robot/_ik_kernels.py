"""numba kernel of :func:`robot.ik.ik_batch`'s hot part: the closed-form branches
(:mod:`robot.ik_closed_form`, the same steps in the same order), their wrap into the limits and the
FK check of every in-limit branch against its pose.

The numpy functions of :mod:`robot.ik_closed_form` stay the reference the tests hold this kernel to
(tests/robot/test_ik.py: the same roots and verdicts, angles within 1e-9 rad; measured 1.3e-11).
Per (pose, q7) item the numpy version spent its time in small batched 3×3 products and
temporaries; the kernel does it in registers, ≈ 12× less for these steps and 4.1× for the whole
`ik_batch` with its Newton refinement and duplicate drop (bench/robot.py, docs/benchmarks.md round 8).

Everything is float64, `fastmath=False`, serial (one item per outer iteration). Shapes: poses
(N, 4, 4), q7 (N,); geometry: c (7, 3, 3), t (7, 3), tool_inv (4, 4), shoulder (3,), a (3,),
scalars q4_a, q4_b, q4_k0, psi; limits lo, hi (7,); the FK path to `right_gripper`: origins
(K, 4, 4) and revolute (K,) (1: the step is followed by Rz of the next joint). Results: sols
(N, 8, 7) (NaN where a root does not exist) and state (N, 8) int8: 0 rejected (out of limits, no
root, or FK far off), 1 verified, 2 near (to be refined by Newton steps, robot.ik_refine).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

STATE_REJECTED, STATE_VERIFIED, STATE_NEAR = 0, 1, 2
_TWO_PI = 2.0 * math.pi
_LIMIT_SNAP = 1e-9
_SHOULDER_SINGULAR = 1e-7
_ROOT_SLACK = 1e-9


@njit(cache=True, fastmath=False)
def _roots(a, b, k):
    """Roots (x1, x2) of a cos x + b sin x = k (NaN, NaN when |k| / √(a²+b²) > 1 + 1e-9)."""
    ratio = k / math.hypot(a, b)
    if not abs(ratio) <= 1.0 + _ROOT_SLACK:
        return math.nan, math.nan
    delta = math.acos(min(max(ratio, -1.0), 1.0))
    phi = math.atan2(b, a)
    return phi + delta, phi - delta


@njit(cache=True, fastmath=False)
def _mul33(x, y, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = x[i, 0] * y[0, j] + x[i, 1] * y[1, j] + x[i, 2] * y[2, j]


@njit(cache=True, fastmath=False)
def _mul_rz(x, angle, out):
    """out = x · Rz(angle) (3×3)."""
    c, s = math.cos(angle), math.sin(angle)
    for i in range(3):
        out[i, 0] = x[i, 0] * c + x[i, 1] * s
        out[i, 1] = -x[i, 0] * s + x[i, 1] * c
        out[i, 2] = x[i, 2]


@njit(cache=True, fastmath=False)
def _wrap(q, lo, hi):
    """robot.ik_closed_form.wrap_into_limits of one angle."""
    if math.isnan(q):
        return q
    w = q - _TWO_PI * math.floor((q - lo + _LIMIT_SNAP) / _TWO_PI)
    if w < lo:
        w = lo
    if w <= hi + _LIMIT_SNAP and w > hi:
        w = hi
    return w


@njit(cache=True, fastmath=False)
def _eef(q, origins, revolute, frame, tmp):
    """FK of `right_gripper` for q (7,) into frame (3, 4): the product of the path's origins, each
    revolute step followed by Rz(q_j)."""
    for i in range(3):
        for j in range(4):
            frame[i, j] = 1.0 if i == j else 0.0
    ji = 0
    for k in range(origins.shape[0]):
        o = origins[k]
        for i in range(3):
            for j in range(4):
                v = frame[i, 0] * o[0, j] + frame[i, 1] * o[1, j] + frame[i, 2] * o[2, j]
                tmp[i, j] = v + frame[i, 3] if j == 3 else v
        if revolute[k]:
            c, s = math.cos(q[ji]), math.sin(q[ji])
            ji += 1
            for i in range(3):
                frame[i, 0] = tmp[i, 0] * c + tmp[i, 1] * s
                frame[i, 1] = -tmp[i, 0] * s + tmp[i, 1] * c
                frame[i, 2] = tmp[i, 2]
                frame[i, 3] = tmp[i, 3]
        else:
            for i in range(3):
                for j in range(4):
                    frame[i, j] = tmp[i, j]


@njit(cache=True, fastmath=False)
def _pose_error(frame, pose):
    """robot.ik_refine.pose_error of one FK frame (3, 4) against a target pose (4, 4)."""
    dp = 0.0
    for i in range(3):
        e = frame[i, 3] - pose[i, 3]
        dp += e * e
    tr = 0.0
    chord = 0.0
    for i in range(3):
        for j in range(3):
            tr += frame[i, j] * pose[i, j]
            e = frame[i, j] - pose[i, j]
            chord += e * e
    chord = math.sqrt(chord)
    if chord < 1e-3:
        ang = 2.0 * math.asin(min(max(chord / (2.0 * math.sqrt(2.0)), 0.0), 1.0))
    else:
        ang = math.acos(min(max((tr - 1.0) / 2.0, -1.0), 1.0))
    return math.sqrt(dp), ang


@njit(cache=True, fastmath=False)
def ik_branches(poses, q7, c, t, tool_inv, shoulder, a, q4_a, q4_b, q4_k0, psi, lo, hi, origins, revolute,
                pos_tol, rot_tol, refine_pos, refine_rot, sols, state):
    """Every closed-form branch of each (pose, q7) item, wrapped into [lo, lo + 2π), checked against
    the limits and by FK (see the module docstring for shapes and the meaning of `state`)."""
    n = poses.shape[0]
    r7 = np.empty((3, 3))
    r6 = np.empty((3, 3))
    tmp = np.empty((3, 3))
    tmp2 = np.empty((3, 3))
    m0 = np.empty((3, 3))
    r36 = np.empty((3, 3))
    frame = np.empty((3, 4))
    ftmp = np.empty((3, 4))
    c0t = c[0].T.copy()
    c6t = c[6].T.copy()
    d = np.empty(3)
    p = np.empty(3)
    v = np.empty(3)
    q = np.empty(7)
    for it in range(n):
        pose = poses[it]
        # 1. frame 6: T_7 = T_g · T_g_in_7⁻¹, R_6 = R_7 Rz(q7)ᵀ C_7ᵀ, O_6 = O_7 − R_6 t_7.
        for i in range(3):
            for j in range(3):
                r7[i, j] = (pose[i, 0] * tool_inv[0, j] + pose[i, 1] * tool_inv[1, j]
                            + pose[i, 2] * tool_inv[2, j] + pose[i, 3] * tool_inv[3, j])
        cq, sq = math.cos(q7[it]), math.sin(q7[it])
        for i in range(3):  # R_7 · Rz(q7)ᵀ
            tmp[i, 0] = r7[i, 0] * cq - r7[i, 1] * sq
            tmp[i, 1] = r7[i, 0] * sq + r7[i, 1] * cq
            tmp[i, 2] = r7[i, 2]
        _mul33(tmp, c6t, r6)
        for i in range(3):
            o7 = (pose[i, 0] * tool_inv[0, 3] + pose[i, 1] * tool_inv[1, 3]
                  + pose[i, 2] * tool_inv[2, 3] + pose[i, 3] * tool_inv[3, 3])
            o6 = o7 - (r6[i, 0] * t[6, 0] + r6[i, 1] * t[6, 1] + r6[i, 2] * t[6, 2])
            d[i] = shoulder[i] - o6
        for i in range(3):  # p = R_6ᵀ d
            p[i] = r6[0, i] * d[0] + r6[1, i] * d[1] + r6[2, i] * d[2]
        _mul33(c0t, r6, m0)  # C_1ᵀ R_6
        row = c[5, 2]
        a6 = row[0] * p[0] + row[1] * p[1]
        b6 = row[1] * p[0] - row[0] * p[1]
        # 2. q4 from the elbow triangle.
        k4 = q4_k0 - 0.5 * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        r4 = _roots(q4_a, q4_b, k4)
        for i4 in range(2):
            q4 = r4[i4]
            ca, sa = math.cos(q4), math.sin(q4)
            o0 = a[0] * ca + a[1] * sa - t[4, 0]
            o1 = -a[0] * sa + a[1] * ca - t[4, 1]
            o2 = a[2] - t[4, 2]
            for i in range(3):  # v = C_5ᵀ (O_2 in frame 4 − t_5)
                v[i] = c[4, 0, i] * o0 + c[4, 1, i] * o1 + c[4, 2, i] * o2
            # 3. q6: w_z(q6) = v_z.
            r6roots = _roots(a6, b6, v[2] - row[2] * p[2])
            for i6 in range(2):
                q6 = r6roots[i6]
                c6, s6 = math.cos(q6), math.sin(q6)
                rpx, rpy, rpz = c6 * p[0] - s6 * p[1], s6 * p[0] + c6 * p[1], p[2]
                w0 = c[5, 0, 0] * rpx + c[5, 0, 1] * rpy + c[5, 0, 2] * rpz
                w1 = c[5, 1, 0] * rpx + c[5, 1, 1] * rpy + c[5, 1, 2] * rpz
                # 4. q5 from the same vector in the xy-plane.
                q5 = math.atan2(v[1], v[0]) - math.atan2(w1, w0)
                # 5. the shoulder: M = C_1ᵀ R_6 (C_4 Rz(q4) C_5 Rz(q5) C_6 Rz(q6))ᵀ, ZYZ angles.
                _mul_rz(c[3], q4, tmp)
                _mul33(tmp, c[4], tmp2)
                _mul_rz(tmp2, q5, tmp)
                _mul33(tmp, c[5], tmp2)
                _mul_rz(tmp2, q6, r36)
                for i in range(3):
                    for j in range(3):
                        tmp[i, j] = m0[i, 0] * r36[j, 0] + m0[i, 1] * r36[j, 1] + m0[i, 2] * r36[j, 2]
                sb = math.hypot(tmp[0, 2], tmp[1, 2])
                if sb < _SHOULDER_SINGULAR:
                    half = 0.5 * math.atan2(tmp[1, 0], tmp[0, 0])
                    shoulders = ((half - psi, 0.0, half + psi), (half - psi, -0.0, half + psi))
                else:
                    beta = math.atan2(sb, tmp[2, 2])
                    alpha = math.atan2(tmp[1, 2], tmp[0, 2])
                    gamma = math.atan2(tmp[2, 1], -tmp[2, 0])
                    shoulders = ((alpha - psi, beta, gamma + psi),
                                 (alpha + math.pi - psi, -beta, gamma + math.pi + psi))
                for ish in range(2):
                    br = 4 * i4 + 2 * i6 + ish
                    q[0], q[1], q[2] = shoulders[ish]
                    q[3], q[4], q[5], q[6] = q4, q5, q6, q7[it]
                    inside = True
                    for j in range(7):
                        x = _wrap(q[j], lo[j], hi[j])
                        q[j] = x
                        sols[it, br, j] = x
                        if not (x >= lo[j] and x <= hi[j]):
                            inside = False
                    if not inside:
                        state[it, br] = STATE_REJECTED
                        continue
                    _eef(q, origins, revolute, frame, ftmp)
                    dp, dr = _pose_error(frame, pose)
                    if dp <= pos_tol and dr <= rot_tol:
                        state[it, br] = STATE_VERIFIED
                    elif dp < refine_pos and dr < refine_rot:
                        state[it, br] = STATE_NEAR
                    else:
                        state[it, br] = STATE_REJECTED


@njit(cache=True, fastmath=False)
def drop_duplicates(sols, valid, tol):
    """Duplicate branches dropped in place (the numpy rule it replaced in robot.ik): in each row of
    sols (N, 8, 7), a valid branch within
    `tol` (max-norm) of an earlier valid branch is invalidated; "valid" is the row's validity
    before any is dropped (a branch equal to a dropped one is dropped too)."""
    n, m, dof = sols.shape
    drop = np.zeros(m, dtype=np.bool_)
    for r in range(n):
        count = 0
        for i in range(m):
            if valid[r, i]:
                count += 1
        if count < 2:
            continue
        for i in range(m):
            drop[i] = False
            if not valid[r, i]:
                continue
            for j in range(i):
                if not valid[r, j]:
                    continue
                same = True
                for k in range(dof):
                    if not abs(sols[r, i, k] - sols[r, j, k]) < tol:
                        same = False
                        break
                if same:
                    drop[i] = True
                    break
        for i in range(m):
            if drop[i]:
                valid[r, i] = False
