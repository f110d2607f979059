"""Compiled (numba) loops for the point clouds: the same arithmetic as the numpy path of
:mod:`training.pointcloud`, fused so that each point (xyz and label) is written once without
temporaries.

Randomness: the caller draws the discrete counts (points per primitive) and 64-bit keys per
sample with its numpy Generator; every other random bit is a SplitMix64 output of a key
(output i of key k: mix(k + (i + 1)·φ), :func:`training.pointcloud.splitmix_stream`), which both
paths compute identically, so both give the same points (to float32 rounding, < 1e-6 m). The bit
layout is documented in :mod:`training.pointcloud` ("Random bits").
"""

from __future__ import annotations

import numpy as np
from numba import njit

_U24 = np.float32(1.0 / 16777216.0)  # 2^-24
_U20 = np.float32(1.0 / 1048576.0)  # 2^-20
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_LOW32 = np.uint64(0xFFFFFFFF)
_LOW24 = np.uint64(0xFFFFFF)
_LOW20 = np.uint64(0xFFFFF)
_RETRY = np.uint64(1 << 20)  # retry counter stride per point: draw k of point j is j·2^20 + k


@njit(cache=True, nogil=True, inline="always")
def _mix(z):  # pragma: no cover - compiled
    """SplitMix64's output function of a state (uint64)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, nogil=True, inline="always")
def _centred20(a):  # pragma: no cover - compiled
    """A 20-bit integer -> the odd grid point (2a + 1 − 2^20) / 2^20 in (−1, 1), exact in float32."""
    return np.float32(np.int64(a) * 2 + 1 - (1 << 20)) * _U20


@njit(cache=True, nogil=True, inline="always")
def _curved(x, j, kr):  # pragma: no cover - compiled
    """(X, Y, γ) of a curved-face point: (X, Y) uniform in the unit disc by rejection from the
    20-bit grid (bits 44–63, 24–43 of x, then of retry k = 1, 2, …: output j·2^20 + k of the
    retry key kr's stream), γ = the accepted draw's low 24 bits · 2^-24 − 1/2."""
    k = np.uint64(0)
    while True:
        xx = _centred20(x >> np.uint64(44))
        yy = _centred20((x >> np.uint64(24)) & _LOW20)
        if xx * xx + yy * yy < np.float32(1.0):
            return xx, yy, np.float32(x & _LOW24) * _U24 - np.float32(0.5)
        k += np.uint64(1)
        x = _mix(kr + (np.uint64(j) * _RETRY + k + np.uint64(1)) * _GOLDEN)


@njit(cache=True, nogil=True, inline="always")
def _face_histogram(hist, th, m1, cnt, kf, i, fx):  # pragma: no cover - compiled
    """Faces of `cnt` points of one primitive from the face stream (point i: half i & 1 of output
    i // 2, low half first): hist[f] += points on face f. Returns the advanced (i, fx)."""
    for _ in range(cnt):
        if (i & 1) == 0:
            fx = _mix(kf + np.uint64(i // 2 + 1) * _GOLDEN)
            r = fx & _LOW32
        else:
            r = fx >> np.uint64(32)
        face = 0
        for t in range(m1):
            face += r >= th[t]
        hist[face] += 1
        i += 1
    return i, fx


@njit(cache=True, nogil=True)
def obstacle_points(planes, kind, face0, nface, thresholds, scene, counts, keys, f, label, rows, out):  # pragma: no cover
    """Points on the primitives' surfaces, primitive by primitive, face by face.

    planes (12, S·F) float32 face parameters (c, a, b, n) of row s·F + face; kind (S·F,) int8
    (0 rectangle, 1 disc, 2 cylinder side); face0 (P,), nface (P,) int64: first face and face
    count of primitive p; thresholds (S, P, m - 1) uint64: a 32-bit r picks face
    Σ_t [r ≥ thresholds[s, p, t]]; scene (B,) int64; counts (B, P) int64 points per primitive
    (Σ = n); keys (B, 3) uint64 (face, point and retry streams); rows (B,) int64: sample b is
    written to out[rows[b]]; out (R, n, 3 or 4) float32 (may be strided; a 4th column gets `label`).
    """
    with_label = out.shape[2] > 3
    m1 = thresholds.shape[2]
    hist = np.zeros(m1 + 1, np.int64)
    th = np.empty(max(m1, 1), np.uint64)
    for b in range(scene.shape[0]):
        s, kf, ku, kr, ob = scene[b], keys[b, 0], keys[b, 1], keys[b, 2], rows[b]
        i, j, fx = 0, 0, np.uint64(0)
        for p in range(counts.shape[1]):
            if counts[b, p] == 0:
                continue
            for t in range(m1):
                th[t] = thresholds[s, p, t]
            hist[:] = 0
            i, fx = _face_histogram(hist, th, m1, counts[b, p], kf, i, fx)
            for q in range(nface[p]):
                row = s * f + face0[p] + q
                c0, c1, c2 = planes[0, row], planes[1, row], planes[2, row]
                a0, a1, a2 = planes[3, row], planes[4, row], planes[5, row]
                b0, b1, b2 = planes[6, row], planes[7, row], planes[8, row]
                n0, n1, n2 = planes[9, row], planes[10, row], planes[11, row]
                k = kind[row]
                for _ in range(hist[q]):
                    x = _mix(ku + np.uint64(j + 1) * _GOLDEN)
                    if k == 0:
                        alpha = np.float32(x >> np.uint64(40)) * _U24 - np.float32(0.5)
                        beta = np.float32((x >> np.uint64(16)) & _LOW24) * _U24 - np.float32(0.5)
                        gamma = np.float32(0.0)
                    else:
                        alpha, beta, gamma = _curved(x, j, kr)
                        if k == 1:
                            gamma = np.float32(0.0)
                        else:
                            rho = np.float32(np.sqrt(alpha * alpha + beta * beta))
                            alpha, beta = alpha / rho, beta / rho
                    out[ob, j, 0] = ((c0 + alpha * a0) + beta * b0) + gamma * n0
                    out[ob, j, 1] = ((c1 + alpha * a1) + beta * b1) + gamma * n1
                    out[ob, j, 2] = ((c2 + alpha * a2) + beta * b2) + gamma * n2
                    if with_label:
                        out[ob, j, 3] = label
                    j += 1


@njit(cache=True, nogil=True)
def link_points(pool, seg_start, seg_size, seg_frame, seg_out, seg_count, keys, frames, label, rows, out):  # pragma: no cover
    """pool (P, 3) float32 grouped by segment; per segment s: rows [seg_start, +seg_size) of the
    pool, frame index seg_frame, output columns [seg_out, +seg_count); keys (B,) uint64: output
    column i takes pool row seg_start + ⌊(x_i >> 32) · seg_size / 2^32⌋ for x_i = output i of the
    key's stream; frames (B, L, 4, 4) float32; rows (B,) int64: sample b is written to
    out[rows[b]]; out (R, N, 3 or 4) (4th column: `label`)."""
    with_label = out.shape[2] > 3
    for b in range(keys.shape[0]):
        key, ob = keys[b], rows[b]
        for s in range(seg_start.shape[0]):
            k = seg_frame[s]
            r00, r01, r02, t0 = frames[b, k, 0, 0], frames[b, k, 0, 1], frames[b, k, 0, 2], frames[b, k, 0, 3]
            r10, r11, r12, t1 = frames[b, k, 1, 0], frames[b, k, 1, 1], frames[b, k, 1, 2], frames[b, k, 1, 3]
            r20, r21, r22, t2 = frames[b, k, 2, 0], frames[b, k, 2, 1], frames[b, k, 2, 2], frames[b, k, 2, 3]
            size = np.uint64(seg_size[s])
            for i in range(seg_out[s], seg_out[s] + seg_count[s]):
                x = _mix(key + np.uint64(i + 1) * _GOLDEN)
                q = np.int64(((x >> np.uint64(32)) * size) >> np.uint64(32)) + seg_start[s]
                px, py, pz = pool[q, 0], pool[q, 1], pool[q, 2]
                out[ob, i, 0] = ((r00 * px + r01 * py) + r02 * pz) + t0
                out[ob, i, 1] = ((r10 * px + r11 * py) + r12 * pz) + t1
                out[ob, i, 2] = ((r20 * px + r21 * py) + r22 * pz) + t2
                if with_label:
                    out[ob, i, 3] = label
