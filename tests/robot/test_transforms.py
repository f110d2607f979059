"""robot.transforms: the one-matrix / one-quaternion paths are the batched paths, bit for bit."""

from __future__ import annotations

import numpy as np

from robot.transforms import matrix_to_quat, quat_to_matrix


def _batched(r: np.ndarray) -> np.ndarray:
    """matrix_to_quat through its batched path (two copies of the matrix, the first row kept)."""
    return matrix_to_quat(np.stack([r, r]))[0]


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i] = r[j, j] = c
    r[i, j], r[j, i] = -s, s
    return r


def test_one_matrix_equals_the_batched_path_bit_for_bit():
    rng = np.random.default_rng(11)
    q = rng.normal(size=(20000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    mats = list(quat_to_matrix(q))
    mats += list(quat_to_matrix(q).round(3))  # not quite orthonormal: still the same arithmetic
    # every branch of the largest candidate (w, x, y, z) and its ties: identity, half turns, quarter turns
    mats += [np.eye(3), _rot("x", np.pi), _rot("y", np.pi), _rot("z", np.pi), _rot("x", np.pi / 2),
             _rot("y", -np.pi / 2), _rot("z", np.pi / 2), _rot("x", np.pi) @ _rot("y", np.pi / 2)]
    seen = set()
    for r in mats:
        one = matrix_to_quat(r)
        assert one.shape == (4,) and one.tobytes() == _batched(r).tobytes()
        assert matrix_to_quat(r[None]).shape == (1, 4) and matrix_to_quat(r[None])[0].tobytes() == one.tobytes()
        tr = np.trace(r)
        seen.add(int(np.argmax([1 + tr, 1 + r[0, 0] - r[1, 1] - r[2, 2], 1 - r[0, 0] + r[1, 1] - r[2, 2],
                                1 - r[0, 0] - r[1, 1] + r[2, 2]])))
    assert seen == {0, 1, 2, 3}


def test_one_matrix_keeps_w_non_negative_and_round_trips():
    for axis in "xyz":
        for angle in np.linspace(-np.pi, np.pi, 37):
            r = _rot(axis, angle)
            q = matrix_to_quat(r)
            assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
            assert np.allclose(quat_to_matrix(q), r, atol=1e-12)


def test_a_matrix_with_nan_takes_the_batched_path():
    r = np.eye(3)
    r[0, 1] = np.nan
    assert np.array_equal(matrix_to_quat(r), _batched(r), equal_nan=True)


def test_one_quaternion_equals_the_batched_path_bit_for_bit():
    rng = np.random.default_rng(12)
    qs = list(rng.normal(size=(20000, 4)))  # not normalised: the normalisation is part of it
    qs += [np.array([1.0, 0, 0, 0]), np.array([0, 1.0, 0, 0]), np.array([-0.5, 0.5, -0.5, 0.5]), np.array([3.0, 0, 4.0, 0])]
    for q in qs:
        one = quat_to_matrix(q)
        assert one.shape == (3, 3) and one.tobytes() == quat_to_matrix(np.stack([q, q]))[0].tobytes()
        assert quat_to_matrix(q[None]).shape == (1, 3, 3) and quat_to_matrix(q[None])[0].tobytes() == one.tobytes()
    bad = np.array([np.nan, 0.0, 0.0, 1.0])
    assert np.array_equal(quat_to_matrix(bad), quat_to_matrix(np.stack([bad, bad]))[0], equal_nan=True)
