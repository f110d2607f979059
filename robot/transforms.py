"""Rigid transforms, batched. Quaternions are (w, x, y, z); poses are 4×4 homogeneous matrices.

`pose7` is the storage form of a pose: position xyz followed by the quaternion wxyz, shape (..., 7).
"""

from __future__ import annotations

import math

import numpy as np


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) in (w, x, y, z); normalises first."""
    q = np.asarray(q, dtype=np.float64)
    if q.size == 4 and np.isfinite(q).all():  # one quaternion (scene generation: one box at a time)
        return _quat_to_matrix_one(q.reshape(4)).reshape(q.shape[:-1] + (3, 3))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _quat_to_matrix_one(q: np.ndarray) -> np.ndarray:
    """quat_to_matrix of one (4,) quaternion in Python floats, bit for bit the batched form (numpy's
    norm of 4 values sums them left to right; tests/robot/test_transforms.py)."""
    w, x, y, z = q.tolist()
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = (q / n).tolist()
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) in (w, x, y, z) with w ≥ 0 from rotation matrices (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    if r.size == 9 and np.isfinite(r).all():  # one matrix (scene generation converts thousands, one by one)
        return _matrix_to_quat_one(r.reshape(3, 3)).reshape(r.shape[:-2] + (4,))
    m = r.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack(
        [
            1 + tr,
            1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    q = np.empty((m.shape[0], 4))
    s = np.sqrt(np.maximum(cand[np.arange(len(k)), k], 1e-300)) * 2  # s = 4 * |component|
    # Each branch uses the largest component for numerical stability.
    b = k == 0
    q[b] = np.stack([s[b] / 4, (m[b, 2, 1] - m[b, 1, 2]) / s[b], (m[b, 0, 2] - m[b, 2, 0]) / s[b], (m[b, 1, 0] - m[b, 0, 1]) / s[b]], -1)
    b = k == 1
    q[b] = np.stack([(m[b, 2, 1] - m[b, 1, 2]) / s[b], s[b] / 4, (m[b, 0, 1] + m[b, 1, 0]) / s[b], (m[b, 0, 2] + m[b, 2, 0]) / s[b]], -1)
    b = k == 2
    q[b] = np.stack([(m[b, 0, 2] - m[b, 2, 0]) / s[b], (m[b, 0, 1] + m[b, 1, 0]) / s[b], s[b] / 4, (m[b, 1, 2] + m[b, 2, 1]) / s[b]], -1)
    b = k == 3
    q[b] = np.stack([(m[b, 1, 0] - m[b, 0, 1]) / s[b], (m[b, 0, 2] + m[b, 2, 0]) / s[b], (m[b, 1, 2] + m[b, 2, 1]) / s[b], s[b] / 4], -1)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(r.shape[:-2] + (4,))


def _matrix_to_quat_one(m: np.ndarray) -> np.ndarray:
    """matrix_to_quat of one (3, 3) matrix in Python floats: the same IEEE operations in the same
    order as the batched form (sums left to right, numpy's norm of 4 values sequential, the first
    largest candidate), so the result is bit for bit the same (tests/robot/test_transforms.py)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()
    tr = m00 + m11 + m22
    cand = (1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22)
    k = max(range(4), key=cand.__getitem__)
    s = math.sqrt(max(cand[k], 1e-300)) * 2
    if k == 0:
        q = (s / 4, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif k == 1:
        q = ((m21 - m12) / s, s / 4, (m01 + m10) / s, (m02 + m20) / s)
    elif k == 2:
        q = ((m02 - m20) / s, (m01 + m10) / s, s / 4, (m12 + m21) / s)
    else:
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, s / 4)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    q = np.array(q) / n
    if q[0] < 0:
        q *= -1
    return q


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF convention: R = Rz(yaw) · Ry(pitch) · Rx(roll); rpy (..., 3) -> (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=np.float64)
    r, p, y = np.moveaxis(rpy, -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty(rpy.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4×4 poses (..., 4, 4) from rotations (..., 3, 3) and translations (..., 3)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    translation = np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    t = np.zeros(shape + (4, 4))
    t[..., :3, :3] = rotation
    t[..., :3, 3] = translation
    t[..., 3, 3] = 1.0
    return t


def pose7_to_matrix(pose7: np.ndarray) -> np.ndarray:
    """(..., 7) xyz + wxyz -> (..., 4, 4)."""
    pose7 = np.asarray(pose7, dtype=np.float64)
    return make_pose(quat_to_matrix(pose7[..., 3:7]), pose7[..., :3])


def matrix_to_pose7(t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 7) xyz + wxyz (w ≥ 0)."""
    t = np.asarray(t, dtype=np.float64)
    return np.concatenate([t[..., :3, 3], matrix_to_quat(t[..., :3, :3])], axis=-1)


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    t = np.asarray(t, dtype=np.float64)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    return make_pose(rt, -np.einsum("...ij,...j->...i", rt, t[..., :3, 3]))


def rotation_angle(r_a: np.ndarray, r_b: np.ndarray) -> np.ndarray:
    """Geodesic angle [rad] between rotations (..., 3, 3): arccos((tr(RaᵀRb) − 1) / 2)."""
    tr = np.einsum("...ij,...ij->...", np.asarray(r_a), np.asarray(r_b))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def rot_z(angle: np.ndarray | float) -> np.ndarray:
    """Rotations (..., 3, 3) about z by `angle` [rad]."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out
