"""Spline smoothing and retiming under the Panda's velocity and acceleration limits: the
time-optimal (toppra) default with its near-constant speed between short ramps, and minimum-jerk."""

from __future__ import annotations

import numpy as np
import pytest

from experts.metrics import max_jerk, step_profile
from experts.smoothing import RETIMERS, SmoothingConfig, interpolate_path, resample_polyline, smooth_path
from robot.constants import ACCELERATION_LIMITS, NEUTRAL_CONFIG, REAL_JOINT_LIMITS, VELOCITY_LIMITS

MIN_JERK = SmoothingConfig(retiming="min_jerk")
NO_CRUISE = SmoothingConfig(toppra_min_end_step_ratio=0.0)  # purely time-optimal


def _limits_hold(traj: np.ndarray, duration: float) -> None:
    """The stored (trajectory, duration) respects the limits: the duration is stretched until the
    finite differences of the 50 steps do, so this holds to round-off, not to a tolerance."""
    dt = duration / (traj.shape[0] - 1)
    vel = np.diff(traj, axis=0) / dt
    acc = np.diff(traj, n=2, axis=0) / dt**2
    assert np.all(np.abs(vel) <= VELOCITY_LIMITS * (1 + 1e-9))
    assert np.all(np.abs(acc) <= ACCELERATION_LIMITS * (1 + 1e-9))


def _random_paths(n: int = 24, seed: int = 0) -> list[np.ndarray]:
    """A fixed set of joint-space paths (2–8 knots, steps of ≈ 0.1–1.2 rad per joint) inside the limits."""
    rng = np.random.default_rng(seed)
    lo, hi = REAL_JOINT_LIMITS[:, 0] + 0.1, REAL_JOINT_LIMITS[:, 1] - 0.1
    out = []
    for i in range(n):
        k = 2 + i % 7
        scale = rng.uniform(0.1, 1.2)
        steps = rng.normal(0.0, scale, (k - 1, 7))
        path = np.clip(np.asarray(NEUTRAL_CONFIG) + np.concatenate([np.zeros((1, 7)), np.cumsum(steps, axis=0)]), lo, hi)
        out.append(path)
    return out


def _corner_path() -> np.ndarray:
    q0 = np.asarray(NEUTRAL_CONFIG)
    a, b, c = q0.copy(), q0.copy(), q0.copy()
    b[0] += 1.0
    c[0] += 1.0
    c[1] += 0.8
    return np.stack([a, b, c])


@pytest.mark.parametrize("retiming", RETIMERS)
def test_spline_endpoints_limits_and_jerk(retiming):
    path = _corner_path()
    out = smooth_path(path, config=SmoothingConfig(retiming=retiming))
    assert out.trajectory.shape == (50, 7)
    np.testing.assert_array_equal(out.trajectory[0], path[0])
    np.testing.assert_array_equal(out.trajectory[-1], path[-1])
    assert out.method == "unchecked" and out.retiming == retiming
    assert out.duration_s > 0
    _limits_hold(out.trajectory, out.duration_s)
    assert max_jerk(out.trajectory) < 0.15
    steps = np.linalg.norm(np.diff(out.trajectory, axis=0), axis=1)
    if retiming == "min_jerk":  # a rest-to-rest bell: the first and last steps are tiny
        assert steps[0] < 0.05 * steps.max() and steps[-1] < 0.05 * steps.max()
    else:  # short ramps: the first and last steps are a sizeable share of the mean step
        assert steps[0] >= 0.05 * steps.mean() and steps[-1] >= 0.05 * steps.mean()


def test_toppra_duration_matches_the_analytic_time_optimum():
    """One joint moving L rad (velocity-limited): the time-optimal rest-to-rest motion is a trapezoid
    with T = L / v + v / a; in the middle the 50 steps are equal (constant speed at the limit)."""
    q0 = np.asarray(NEUTRAL_CONFIG)
    for joint, length in ((0, 3.0), (1, 2.5), (6, 4.0)):
        goal = q0.copy()
        goal[joint] = q0[joint] + length if q0[joint] + length < REAL_JOINT_LIMITS[joint, 1] else q0[joint] - length
        out = smooth_path(np.stack([q0, goal]))
        v, a = VELOCITY_LIMITS[joint], ACCELERATION_LIMITS[joint]
        assert out.retiming == "toppra"
        assert out.duration_s == pytest.approx(length / v + v / a, rel=0.02)
        steps = np.abs(np.diff(out.trajectory[:, joint]))
        ramp = int(np.ceil((v / a) / (out.duration_s / 49))) + 1  # steps inside an acceleration ramp
        middle = steps[ramp:-ramp]
        assert middle.size > 20 and np.ptp(middle) < 1e-3 * middle.mean()
        assert middle.mean() == pytest.approx(v * out.duration_s / 49, rel=0.01)
        _limits_hold(out.trajectory, out.duration_s)
    # an acceleration-limited short move (the cruise rule off): a triangle, T = 2 sqrt(L / a)
    goal = q0.copy()
    goal[0] += 0.2
    out = smooth_path(np.stack([q0, goal]), config=NO_CRUISE)
    assert out.duration_s == pytest.approx(2 * np.sqrt(0.2 / ACCELERATION_LIMITS[0]), rel=0.02)


def test_first_step_ratio_on_a_fixed_set_of_paths():
    """The default retiming gives every path of a fixed set a first and last step of at least 5 % of
    the mean step; the purely time-optimal profile does for most (short moves that never cruise sit
    at ≈ 2/49); minimum-jerk (the old default) gives each of them well under 1 %."""
    paths = _random_paths()
    new = [step_profile(smooth_path(p).trajectory) for p in paths]
    optimal = [step_profile(smooth_path(p, config=NO_CRUISE).trajectory) for p in paths]
    old = [step_profile(smooth_path(p, config=MIN_JERK).trajectory) for p in paths]
    for key in ("first_step_ratio", "last_step_ratio"):
        ratios = np.array([m[key] for m in new])
        assert ratios.min() >= 0.05 and np.median(ratios) >= 0.08, (key, ratios)
        ratios = np.array([m[key] for m in optimal])
        assert np.mean(ratios >= 0.05) >= 0.85 and ratios.min() >= 0.04, (key, ratios)
    assert max(m["first_step_ratio"] for m in old) < 0.01
    # near-constant speed between short ramps: much less spread of the step lengths than the bell
    assert np.median([m["joint_step_cv"] for m in new]) < 0.6 * np.median([m["joint_step_cv"] for m in old])


def test_cruise_rule_turns_a_triangle_into_a_trapezoid():
    """A short straight move never reaches cruise speed: time-optimally T = 2 sqrt(L / a) and
    q(dt) = a dt² / 2, so first step / mean step = 2 / 49 whatever L. The cruise rule caps the speed
    at half the peak: a trapezoid with ramps of 1/5 of T, first step / mean step = 1 / (98 · 0.2 · 0.8),
    25 % slower (T = 2.5 sqrt(L / a))."""
    q0 = np.asarray(NEUTRAL_CONFIG)
    a = ACCELERATION_LIMITS[2]
    for length in (0.05, 0.1, 0.2):
        goal = q0.copy()
        goal[2] += length
        path = np.stack([q0, goal])
        optimal = smooth_path(path, config=NO_CRUISE)
        assert step_profile(optimal.trajectory)["first_step_ratio"] == pytest.approx(2 / 49, rel=0.03)
        cruise = smooth_path(path)
        assert step_profile(cruise.trajectory)["first_step_ratio"] == pytest.approx(1 / (98 * 0.2 * 0.8), rel=0.05)
        assert cruise.duration_s == pytest.approx(2.5 * np.sqrt(length / a), rel=0.02)
        _limits_hold(cruise.trajectory, cruise.duration_s)


@pytest.mark.parametrize("retiming", RETIMERS)
def test_duration_consistent_with_limits_on_a_fixed_set(retiming):
    """Velocities and accelerations recovered from (trajectory, duration_s) are within the limits,
    and the limit binds (the duration is not padded): the largest ratio is close to 1."""
    cfg = SmoothingConfig(retiming=retiming)
    for path in _random_paths(12, seed=1):
        out = smooth_path(path, config=cfg)
        assert out.retiming == retiming
        _limits_hold(out.trajectory, out.duration_s)
        dt = out.duration_s / 49
        rv = (np.abs(np.diff(out.trajectory, axis=0)) / dt / VELOCITY_LIMITS).max()
        ra = (np.abs(np.diff(out.trajectory, n=2, axis=0)) / dt**2 / ACCELERATION_LIMITS).max()
        assert max(rv, ra) > (0.9 if retiming == "toppra" else 0.3)  # min_jerk bounds the continuous curve
        if retiming == "toppra":  # short time-optimal profiles: small third differences (the jerk check)
            assert max_jerk(out.trajectory) < 0.15


def test_retiming_deterministic():
    for path in _random_paths(4, seed=2):
        a, b = smooth_path(path), smooth_path(path.copy())
        assert a.duration_s == b.duration_s
        np.testing.assert_array_equal(a.trajectory, b.trajectory)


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


def test_closed_form_segment_profile_equals_toppra():
    """The polyline fallback's closed-form time-optimal profile of a straight segment equals what
    TOPP-RA finds on the same segment (a two-knot spline is that straight line)."""
    from experts.smoothing import _retime_linear

    q0 = np.asarray(NEUTRAL_CONFIG)
    for d in (np.array([1.5, -0.4, 0.3, 0.8, 0.0, 0.2, -1.0]), np.array([0.05, 0.02, 0, 0, 0, 0, -0.03])):
        knots = np.stack([q0, q0 + d])
        closed, T_closed, name = _retime_linear(knots, NO_CRUISE)
        via_toppra = smooth_path(knots, config=NO_CRUISE)
        assert name == "toppra" and via_toppra.retiming == "toppra"
        assert T_closed == pytest.approx(via_toppra.duration_s, rel=5e-3)
        np.testing.assert_allclose(closed, via_toppra.trajectory, atol=2e-3 * np.abs(d).max())


@pytest.mark.parametrize("retiming", RETIMERS)
def test_invalid_polyline_reported(retiming):
    path = _corner_path()
    out = smooth_path(path, is_valid=lambda q: np.zeros(len(q), dtype=bool), config=SmoothingConfig(retiming=retiming))
    assert not out.valid and out.method == "linear" and out.retiming == retiming
    _limits_hold(out.trajectory, out.duration_s)
    # the polyline stops at its corner: the steps around the vertex are small, the trajectory stays on the edges
    on_first = np.abs(out.trajectory[:, 1] - path[0, 1]) < 1e-12
    on_second = np.abs(out.trajectory[:, 0] - path[1, 0]) < 1e-12
    assert np.all(on_first | on_second)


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
    with pytest.raises(ValueError, match="retiming must be one of toppra, min_jerk, got 'trapezoid'"):
        SmoothingConfig(retiming="trapezoid")
    with pytest.raises(ValueError, match="toppra_acceleration_scale"):
        SmoothingConfig(toppra_acceleration_scale=0.0)
    with pytest.raises(ValueError, match="toppra_cruise_fraction"):
        SmoothingConfig(toppra_cruise_fraction=1.0)


def test_toppra_retiming_runs_without_importing_matplotlib():
    """toppra imports matplotlib.pyplot for its plots (≈ 0.3 CPU-s a solver process): a process
    that retimes with toppra never imports matplotlib, and a later import of pyplot is the real
    one, which toppra's own reference then forwards to."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import numpy as np\n"
        "from experts.smoothing import SmoothingConfig, smooth_path\n"
        "from robot.constants import NEUTRAL_CONFIG\n"
        "path = np.stack([NEUTRAL_CONFIG, NEUTRAL_CONFIG + 0.3, NEUTRAL_CONFIG + np.r_[0.5, 0, 0, 0, 0, 0, 0.2]])\n"
        "out = smooth_path(path, config=SmoothingConfig(retiming='toppra'))\n"
        "assert 'toppra.algorithm' in sys.modules, 'toppra not used'\n"
        "assert 'matplotlib' not in sys.modules, sorted(m for m in sys.modules if m.startswith('matplotlib'))\n"
        "import matplotlib\n"
        "matplotlib.use('Agg')\n"
        "import matplotlib.pyplot as plt\n"
        "import toppra.algorithm.algorithm as a\n"
        "assert type(plt).__name__ == 'module' and a.plt.figure is plt.figure\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
