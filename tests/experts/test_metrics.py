"""SPARC and the trajectory metrics on analytic cases."""

from __future__ import annotations

import numpy as np
import pytest

from experts.metrics import (
    METRIC_KEYS,
    is_smooth_paper,
    max_jerk,
    pose_errors,
    sparc,
    step_profile,
    trajectory_metrics,
)
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.transforms import make_pose, rot_z


def test_sparc_gaussian_bump_balasubramanian():
    # The example of Balasubramanian et al.: exp(-5 t²) at 100 Hz over [-1, 1) -> -1.414.
    t = np.arange(-1.0, 1.0, 0.01)
    assert sparc(np.exp(-5 * t**2), 0.01) == pytest.approx(-1.414, abs=5e-4)


def test_sparc_min_jerk_bell_and_two_submovements():
    tau = np.linspace(0, 1, 49)
    bell = 30 * tau**2 * (1 - tau) ** 2
    s_bell = sparc(bell, 0.08)
    assert s_bell == pytest.approx(-1.40, abs=0.02)
    # two sub-movements (a pause between two bells) are less smooth: further from zero
    two = np.concatenate([bell[::2], np.zeros(5), bell[::2]])
    assert sparc(two, 0.08) < s_bell - 0.5
    # the paper's "smooth" is the inversion: the bell is *not* smooth by its rule
    assert not is_smooth_paper(s_bell, s_bell)
    assert is_smooth_paper(-2.3, -1.7)


def test_sparc_noise_is_less_smooth_and_scale_invariant():
    rng = np.random.default_rng(0)
    tau = np.linspace(0, 1, 49)
    bell = 30 * tau**2 * (1 - tau) ** 2
    noisy = bell + rng.normal(0, 0.3, bell.shape)
    assert sparc(noisy, 0.08) < sparc(bell, 0.08)
    assert sparc(7.5 * bell, 0.08) == pytest.approx(sparc(bell, 0.08))
    assert sparc(np.zeros(10), 0.08) == 0.0
    with pytest.raises(ValueError, match="at least 2"):
        sparc(np.ones(1), 0.08)


def test_max_jerk_third_difference():
    traj = np.zeros((50, 7))
    traj[:, 2] = np.arange(50) ** 3 * 1e-3  # third difference = 6e-3 everywhere
    assert max_jerk(traj) == pytest.approx(6e-3)
    traj[30, 0] = 0.1  # a spike: third difference up to 3 * 0.1
    assert max_jerk(traj) == pytest.approx(0.3)


def test_pose_errors_wunsch_angle():
    a = make_pose(np.eye(3), np.zeros(3))
    b = make_pose(rot_z(np.radians(30)), np.array([0.03, 0.04, 0.0]))
    pos, ang = pose_errors(a, b)
    assert pos == pytest.approx(0.05)
    assert ang == pytest.approx(30.0)


def test_trajectory_metrics_straight_joint_motion():
    q0 = np.asarray(NEUTRAL_CONFIG)
    traj = np.repeat(q0[None], 50, axis=0)
    traj[:, 6] += np.linspace(0, 0.5, 50)  # pure joint-7 rotation: the EE spins about its axis
    target = eef_pose(traj[-1:])[0]
    m = trajectory_metrics(traj, target)
    assert set(m) == set(METRIC_KEYS)
    assert m["final_position_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["final_rotation_error_deg"] == pytest.approx(0.0, abs=1e-5)
    assert m["ee_rotation_deg"] == pytest.approx(np.degrees(0.5), rel=1e-6)
    assert m["ee_path_length_m"] < 1e-6  # right_gripper lies on joint 7's axis
    assert m["max_jerk"] < 1e-12
    assert np.isnan(trajectory_metrics(traj, None)["final_position_error_m"])
    # constant speed: no rotation beyond the direct one, first/last step = mean step, no spread
    assert m["ee_rotation_excess_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["first_step_ratio"] == pytest.approx(1.0) and m["last_step_ratio"] == pytest.approx(1.0)
    assert m["joint_step_cv"] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(m["duration_s"])
    assert trajectory_metrics(traj, target, duration_s=1.25)["duration_s"] == 1.25


def test_rotation_beyond_direct_counts_a_spin():
    """Joint 7 turns the hand +2.5 rad and back to +0.5 rad: 4.5 rad travelled, 0.5 rad direct,
    so 4.0 rad (229°) beyond the direct rotation."""
    q0 = np.asarray(NEUTRAL_CONFIG)
    traj = np.repeat(q0[None], 50, axis=0)
    traj[:, 6] += np.concatenate([np.linspace(0, 2.5, 25), np.linspace(2.5, 0.5, 26)[1:]])
    m = trajectory_metrics(traj, None)
    assert m["ee_rotation_deg"] == pytest.approx(np.degrees(4.5), rel=1e-6)
    assert m["ee_rotation_excess_deg"] == pytest.approx(np.degrees(4.0), rel=1e-6)


def test_step_profile_of_a_min_jerk_bell_and_a_still_trajectory():
    """A rest-to-rest minimum-jerk bell sampled at 50 steps: first step ≈ 0.4 % of the mean step (the
    figure issue 14 measured on the old data), CV of the steps ≈ 0.65; a still trajectory: NaN."""
    q0 = np.asarray(NEUTRAL_CONFIG)
    tau = np.linspace(0, 1, 50)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    traj = q0 + s[:, None] * np.linspace(0.2, 1.0, 7)
    p = step_profile(traj)
    steps = np.diff(s)
    assert p["first_step_ratio"] == pytest.approx(steps[0] / steps.mean(), rel=1e-9)
    assert 0.003 < p["first_step_ratio"] < 0.005 and p["last_step_ratio"] == pytest.approx(p["first_step_ratio"])
    assert p["joint_step_cv"] == pytest.approx(steps.std() / steps.mean(), rel=1e-9)
    assert 0.6 < p["joint_step_cv"] < 0.7
    still = step_profile(np.repeat(q0[None], 50, axis=0))
    assert all(np.isnan(v) for v in still.values())
