"""Compiled (numba) loops for the point clouds: the same arithmetic as the numpy path of
:mod:`training.pointcloud`, fused so that each point is written once without temporaries.

Every random number is drawn by the caller with its numpy Generator and passed in, so both paths
see the same draws and give the same points (to float32 rounding of cos/sin/sqrt, < 1e-6 m).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = np.float32(2.0 * math.pi)


@njit(cache=True, nogil=True)
def face_points(planes, kind, rows, counts, uv, f, n, out):  # pragma: no cover - compiled
    """planes (12, R) float32, kind (R,) int8, rows (B·F,) int64 into R, counts (B·F,) int64
    summing to n per sample, uv (2, B·n) float32, out (B, n, 3) float32 (may be strided)."""
    j = 0
    for bf in range(rows.shape[0]):
        r = rows[bf]
        b = bf // f
        k = kind[r]
        c0, c1, c2 = planes[0, r], planes[1, r], planes[2, r]
        a0, a1, a2 = planes[3, r], planes[4, r], planes[5, r]
        b0, b1, b2 = planes[6, r], planes[7, r], planes[8, r]
        n0, n1, n2 = planes[9, r], planes[10, r], planes[11, r]
        for _ in range(counts[bf]):
            u = uv[0, j]
            v = uv[1, j]
            gamma = u - np.float32(0.5)
            if k == 0:
                alpha = gamma
                beta = v - np.float32(0.5)
            else:
                theta = v * _TWO_PI
                rho = np.float32(math.sqrt(u)) if k == 1 else np.float32(1.0)
                alpha = rho * np.float32(math.cos(theta))
                beta = rho * np.float32(math.sin(theta))
            p = j - b * n
            out[b, p, 0] = ((c0 + alpha * a0) + beta * b0) + gamma * n0
            out[b, p, 1] = ((c1 + alpha * a1) + beta * b1) + gamma * n1
            out[b, p, 2] = ((c2 + alpha * a2) + beta * b2) + gamma * n2
            j += 1


@njit(cache=True, nogil=True)
def link_points(pool, seg_start, seg_size, seg_frame, seg_out, seg_count, u, frames, out):  # pragma: no cover
    """pool (P, 3) float32 grouped by segment; per segment s: rows [seg_start, +seg_size) of the
    pool, frame index seg_frame, output columns [seg_out, +seg_count); u (B, N) float32 uniforms
    (index = floor(u · seg_size)); frames (B, L, 4, 4) float32; out (B, N, 3)."""
    for b in range(out.shape[0]):
        for s in range(seg_start.shape[0]):
            k = seg_frame[s]
            r00, r01, r02, t0 = frames[b, k, 0, 0], frames[b, k, 0, 1], frames[b, k, 0, 2], frames[b, k, 0, 3]
            r10, r11, r12, t1 = frames[b, k, 1, 0], frames[b, k, 1, 1], frames[b, k, 1, 2], frames[b, k, 1, 3]
            r20, r21, r22, t2 = frames[b, k, 2, 0], frames[b, k, 2, 1], frames[b, k, 2, 2], frames[b, k, 2, 3]
            size = seg_size[s]
            for i in range(seg_out[s], seg_out[s] + seg_count[s]):
                q = min(int(u[b, i] * size), size - 1) + seg_start[s]
                x, y, z = pool[q, 0], pool[q, 1], pool[q, 2]
                out[b, i, 0] = ((r00 * x + r01 * y) + r02 * z) + t0
                out[b, i, 1] = ((r10 * x + r11 * y) + r12 * z) + t1
                out[b, i, 2] = ((r20 * x + r21 * y) + r22 * z) + t2
