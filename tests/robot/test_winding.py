"""robot.winding: the continuous quaternion lift of the hand rotation and the hand-rotation bounds."""

from __future__ import annotations

import numpy as np
import pytest

from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.transforms import matrix_to_quat, rotation_angle
from robot.winding import hand_quaternion_lift, line_hand_rotation, min_hand_rotation


def _random_configs(n: int, seed: int) -> np.ndarray:
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    return np.random.default_rng(seed).uniform(lo, hi, (n, 7))


def _dense_rotation(a: np.ndarray, b: np.ndarray, n: int = 2000) -> float:
    r = eef_pose(a + np.linspace(0, 1, n)[:, None] * (b - a))[:, :3, :3]
    return float(rotation_angle(r[:-1], r[1:]).sum())


def test_lift_is_a_quaternion_of_the_hand_rotation_and_continuous():
    q = _random_configs(500, 0)
    lift = hand_quaternion_lift(q)
    np.testing.assert_allclose(np.linalg.norm(lift, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(lift * matrix_to_quat(eef_pose(q)[:, :3, :3]), axis=1)), 1.0, atol=1e-12)
    # continuous: along a straight joint segment successive lifts never jump to the other sign
    a, b = q[0], q[1]
    path = hand_quaternion_lift(a + np.linspace(0, 1, 400)[:, None] * (b - a))
    assert np.sum(path[:-1] * path[1:], axis=1).min() > 0.99


def test_min_hand_rotation_bounds_every_path_and_sees_the_long_way_round():
    q = _random_configs(40, 1)
    a, b = q[:20], q[20:]
    bound = min_hand_rotation(a, b)
    dense = np.array([_dense_rotation(x, y) for x, y in zip(a, b)])
    assert np.all(dense >= bound - 1e-3)
    direct = rotation_angle(eef_pose(a)[:, :3, :3], eef_pose(b)[:, :3, :3])
    # either the direct angle or the way around
    assert np.all(np.isclose(bound, direct, atol=1e-6) | np.isclose(bound, 2 * np.pi - direct, atol=1e-6))
    # q5 across its limit: hand poses 4 degrees apart, every joint path turns the hand by ~356 degrees
    s = np.array([0.19, 0.07, -0.73, -2.44, 2.73, 2.16, -2.07])
    g = np.array([0.01, 0.11, 0.34, -2.39, -2.58, 2.12, -2.71])
    assert np.degrees(rotation_angle(eef_pose(s)[:3, :3], eef_pose(g)[:3, :3])) < 5.0
    assert np.degrees(min_hand_rotation(s, g))[0] > 350.0
    # the twin of a grasp (q7 + pi, same pose up to Rz(pi)) is half a turn either way
    t = s.copy()
    t[6] += np.pi
    assert np.isclose(min_hand_rotation(s, t)[0], np.pi, atol=1e-9)


def test_line_hand_rotation_matches_dense_sampling():
    q = _random_configs(10, 2)
    a, b = q[:5], q[5:]
    dense = np.array([_dense_rotation(x, y) for x, y in zip(a, b)])
    line = line_hand_rotation(a, b, samples=64)
    assert np.all(line <= dense + 1e-9) and np.all(line >= 0.95 * dense)
    assert np.all(line >= min_hand_rotation(a, b) - 0.05)
    with pytest.raises(ValueError, match="samples must be an integer >= 2"):
        line_hand_rotation(a, b, samples=1)
