"""Compiled (numba) CPU loops for PointNet++ sampling: farthest point sampling and ball query.

The same definitions and float32 arithmetic as the torch path of :mod:`training.pointnet2` (used on
GPUs), without materialising (B, S, N) distance tensors: the ball query scans each centre's points
in index order and stops at the ``nsample``-th neighbour. Inputs are C-contiguous float32 arrays;
outputs int64 indices. No state, no globals; compiled on first use and cached on disk.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fps_kernel", "ball_query_kernel"]


@njit(cache=True, nogil=True)
def fps_kernel(xyz: np.ndarray, npoint: int) -> np.ndarray:
    """xyz (B, N, 3) float32 -> (B, npoint) int64: start at point 0, then repeatedly the point whose
    squared distance to the chosen set is largest (first index on ties). Planar copies of each cloud
    let the distance update vectorise; the argmax is a second pass."""
    b, n = xyz.shape[0], xyz.shape[1]
    out = np.zeros((b, npoint), dtype=np.int64)
    px = np.empty(n, dtype=np.float32)
    py = np.empty(n, dtype=np.float32)
    pz = np.empty(n, dtype=np.float32)
    min_d2 = np.empty(n, dtype=np.float32)
    for i in range(b):
        for k in range(n):
            px[k], py[k], pz[k] = xyz[i, k, 0], xyz[i, k, 1], xyz[i, k, 2]
            min_d2[k] = np.float32(np.inf)
        last = 0
        for j in range(1, npoint):
            lx, ly, lz = px[last], py[last], pz[last]
            for k in range(n):
                dx = px[k] - lx
                dy = py[k] - ly
                dz = pz[k] - lz
                min_d2[k] = min(min_d2[k], dx * dx + dy * dy + dz * dz)
            arg = 0
            best = min_d2[0]
            for k in range(1, n):
                if min_d2[k] > best:
                    best = min_d2[k]
                    arg = k
            out[i, j] = arg
            last = arg
    return out


@njit(cache=True, nogil=True)
def ball_query_kernel(xyz: np.ndarray, centres: np.ndarray, r2: float, nsample: int) -> np.ndarray:
    """xyz (B, N, 3), centres (B, S, 3) float32 -> (B, S, nsample) int64: the first `nsample` point
    indices (index order) with squared distance < r2, padded with the first found (0 if none)."""
    b, n, s = xyz.shape[0], xyz.shape[1], centres.shape[1]
    out = np.zeros((b, s, nsample), dtype=np.int64)
    r2f = np.float32(r2)
    for i in range(b):
        p = xyz[i]
        for c in range(s):
            cx, cy, cz = centres[i, c, 0], centres[i, c, 1], centres[i, c, 2]
            row = out[i, c]
            found = 0
            for k in range(n):
                dx = p[k, 0] - cx
                dy = p[k, 1] - cy
                dz = p[k, 2] - cz
                if dx * dx + dy * dy + dz * dz < r2f:
                    row[found] = k
                    found += 1
                    if found == nsample:
                        break
            if found > 0:
                for k in range(found, nsample):
                    row[k] = row[0]
    return out
