"""Spline smoothing and retiming under the Panda's velocity and acceleration limits."""

from __future__ import annotations

import numpy as np
import pytest

from experts.metrics import max_jerk
from experts.smoothing import SmoothingConfig, interpolate_path, resample_polyline, smooth_path
from robot.constants import ACCELERATION_LIMITS, NEUTRAL_CONFIG, VELOCITY_LIMITS


def _limits_hold(traj: np.ndarray, duration: float) -> None:
    dt = duration / (traj.shape[0] - 1)
    vel = np.diff(traj, axis=0) / dt
    acc = np.diff(traj, n=2, axis=0) / dt**2
    assert np.all(np.abs(vel) <= VELOCITY_LIMITS * 1.01)
    assert np.all(np.abs(acc) <= ACCELERATION_LIMITS * 1.05)


def _corner_path() -> np.ndarray:
    q0 = np.asarray(NEUTRAL_CONFIG)
    a, b, c = q0.copy(), q0.copy(), q0.copy()
    b[0] += 1.0
    c[0] += 1.0
    c[1] += 0.8
    return np.stack([a, b, c])


def test_spline_endpoints_limits_and_jerk():
    path = _corner_path()
    out = smooth_path(path)
    assert out.trajectory.shape == (50, 7)
    np.testing.assert_array_equal(out.trajectory[0], path[0])
    np.testing.assert_array_equal(out.trajectory[-1], path[-1])
    assert out.method == "unchecked"
    assert out.duration_s > 0
    _limits_hold(out.trajectory, out.duration_s)
    assert max_jerk(out.trajectory) < 0.15
    # starts and ends at rest: the first and last steps are tiny compared to the middle ones
    steps = np.linalg.norm(np.diff(out.trajectory, axis=0), axis=1)
    assert steps[0] < 0.05 * steps.max() and steps[-1] < 0.05 * steps.max()


def test_collision_aware_falls_back_when_spline_cuts_the_corner():
    path = _corner_path()
    q0 = path[0]

    # forbid leaving the first edge of the corner sideways (the spline rounds the corner)
    def is_valid(q):
        return ~((q[:, 0] > q0[0] + 0.2) & (q[:, 0] < q0[0] + 0.97) & (np.abs(q[:, 1] - q0[1]) > 0.03))

    assert np.all(is_valid(interpolate_path(path, np.radians(1))))  # the polyline itself is free
    out = smooth_path(path, is_valid=is_valid)
    assert out.valid
    assert out.method in ("refined", "linear")
    # the spline (checked densely) is valid everywhere, not only at the 50 outputs
    assert np.all(is_valid(interpolate_path(out.trajectory, np.radians(0.5))))
    _limits_hold(out.trajectory, out.duration_s)


def test_spline_accepted_when_free():
    out = smooth_path(_corner_path(), is_valid=lambda q: np.ones(len(q), dtype=bool))
    assert out.method == "spline" and out.refinements == 0 and out.valid


def test_invalid_polyline_reported():
    out = smooth_path(_corner_path(), is_valid=lambda q: np.zeros(len(q), dtype=bool))
    assert not out.valid and out.method == "linear"


def test_dense_path_resampled_and_degenerate_path():
    t = np.linspace(0, 1, 2000)[:, None]
    path = np.asarray(NEUTRAL_CONFIG) + t * np.linspace(0.1, 0.7, 7)
    out = smooth_path(path, config=SmoothingConfig(max_knots=50))
    assert out.trajectory.shape == (50, 7)
    _limits_hold(out.trajectory, out.duration_s)
    assert resample_polyline(path, 10).shape == (10, 7)
    still = smooth_path(np.repeat(path[:1], 5, axis=0))
    assert np.all(still.trajectory == path[0]) and still.duration_s == 0.0


def test_interpolate_path_resolution():
    path = _corner_path()
    dense = interpolate_path(path, np.radians(3))
    assert np.abs(np.diff(dense, axis=0)).max() <= np.radians(3) + 1e-12
    np.testing.assert_array_equal(dense[-1], path[-1])


def test_config_validation():
    with pytest.raises(ValueError, match="velocity_scale"):
        SmoothingConfig(velocity_scale=1.5)
    with pytest.raises(ValueError, match="shape"):
        smooth_path(np.zeros((3, 6)))
