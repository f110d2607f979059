"""Trajectory metrics shared by the experts, `mpigen plan` and training's rollout evaluation.

SPARC (spectral arc length, Balasubramanian, Melendez-Calderon, Roby-Brami & Burdet, 2015):
the negative arc length of the normalised magnitude spectrum of a speed profile, over the band
[0, ω_c] where ω_c is the last frequency below the cut-off `fc` whose magnitude is at least the
amplitude threshold. The profile is zero-padded to 2^(ceil(log2 N) + pad_level) samples.

    SPARC = −Σ_k sqrt( (Δf_k / (f_c − f_0))² + (ΔM_k)² )

Sign convention and the paper's "smooth" (read this before using :func:`is_smooth_paper`):
a *smoother* profile has a SPARC value *closer to zero* (a minimum-jerk bell scores ≈ −1.40; a
profile with a plateau or two sub-movements ≈ −2.3). MπNets (appendix H) and its code call a
trajectory smooth when both the joint-speed and the EE-speed SPARC are *below* −1.6, i.e. the
opposite reading. :func:`is_smooth_paper` implements the paper's rule only so our tables can be put
next to the paper's; nothing is rejected on SPARC.

The paper computes SPARC with the sample rate 1 / 0.08 s = 12.5 Hz of the 50 stored steps, so its
10 Hz cut-off lies above the 6.25 Hz Nyquist frequency and the band includes part of the mirrored
spectrum. :func:`trajectory_metrics` follows the paper (dt = 0.08 s) so the figures are comparable.

Quality measures a user checks before training (issue 14; all NaN without a trajectory):

- ``ee_rotation_excess_deg``: the hand rotation travelled (``ee_rotation_deg``, the sum of the angles
  between successive `right_gripper` orientations) minus the angle of the direct rotation from the
  first to the last orientation [deg] (≥ 0 up to round-off: a geodesic on SO(3) is the shortest;
  large values are spins).
- ``first_step_ratio`` / ``last_step_ratio``: ‖q₁ − q₀‖ and ‖q₄₉ − q₄₈‖ divided by the mean joint
  step ‖Δq‖ over the 49 steps. A rest-to-rest minimum-jerk profile gives ≈ 0.004 (a policy trained
  on q_t → q_{t+1} learns to stand still at a start); the time-optimal retiming ≈ 0.05–0.15.
- ``joint_step_cv``: coefficient of variation (population std / mean) of the 49 joint step lengths
  ‖Δq‖: 0 for constant speed, ≈ 0.65 for a minimum-jerk bell.
- ``duration_s``: the trajectory's time span T [s] (49 equal steps, dt = T / 49), given by the
  retimer (experts.smoothing); velocities are Δq / dt. NaN when not given.
"""

from __future__ import annotations

import numpy as np

from robot.kinematics import eef_pose
from robot.transforms import rotation_angle

#: Time between two stored steps assumed by the paper's metrics [s].
PAPER_DT = 0.08
#: The paper's "smooth" threshold (both SPARC values below it).
PAPER_SMOOTH_THRESHOLD = -1.6

#: Metric keys = the index's metric columns (plus max_jerk).
METRIC_KEYS: tuple[str, ...] = (
    "ee_path_length_m",
    "ee_rotation_deg",
    "sparc_joint",
    "sparc_ee",
    "final_position_error_m",
    "final_rotation_error_deg",
    "max_jerk",
    # quality measures (issue 14); schemas.index.QUALITY_COLUMNS
    "duration_s",
    "ee_rotation_excess_deg",
    "first_step_ratio",
    "last_step_ratio",
    "joint_step_cv",
)


def sparc(
    speed: np.ndarray,
    dt: float,
    *,
    pad_level: int = 4,
    fc: float = 10.0,
    amp_threshold: float = 0.05,
) -> float:
    """Spectral arc length of a speed profile.

    Args:
        speed: (N,) speed samples (any unit; the spectrum is normalised), N ≥ 2.
        dt: time between samples [s]; the sample rate is 1 / dt.
        pad_level: zero padding: the FFT has 2^(ceil(log2 N) + pad_level) points.
        fc: cut-off frequency [Hz] (may exceed the Nyquist frequency, as in the paper).
        amp_threshold: amplitude threshold of the adaptive cut-off, relative to the peak.

    Returns:
        SPARC (≤ 0; closer to 0 is smoother). A profile that is zero everywhere returns 0.0.
    """
    speed = np.asarray(speed, dtype=np.float64).ravel()
    if speed.size < 2:
        raise ValueError(f"sparc needs at least 2 samples, got {speed.size}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    fs = 1.0 / dt
    nfft = int(2 ** (int(np.ceil(np.log2(speed.size))) + pad_level))
    freqs = np.arange(nfft) * (fs / nfft)
    mag = np.abs(np.fft.fft(speed, nfft))
    peak = mag.max()
    if peak <= 0:
        return 0.0
    mag = mag / peak
    band = freqs <= fc
    f_sel, m_sel = freqs[band], mag[band]
    above = np.flatnonzero(m_sel >= amp_threshold)
    lo, hi = above[0], above[-1] + 1
    f_sel, m_sel = f_sel[lo:hi], m_sel[lo:hi]
    if f_sel.size < 2:
        return 0.0
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    return float(-np.sum(np.sqrt(df**2 + np.diff(m_sel) ** 2)))


def joint_speed(trajectory: np.ndarray, dt: float = PAPER_DT) -> np.ndarray:
    """(T−1,) joint-space speed ‖Δq‖ / dt [rad/s] of a (T, 7) trajectory."""
    return np.linalg.norm(np.diff(np.asarray(trajectory, dtype=np.float64), axis=0), axis=1) / dt


def ee_speed(ee_positions: np.ndarray, dt: float = PAPER_DT) -> np.ndarray:
    """(T−1,) end-effector speed [m/s] of (T, 3) positions."""
    return np.linalg.norm(np.diff(ee_positions, axis=0), axis=1) / dt


def max_jerk(trajectory: np.ndarray) -> float:
    """max |third difference| over steps and joints [rad] of a (T, 7) trajectory (the reference's jerk)."""
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.shape[0] < 4:
        return 0.0
    return float(np.abs(np.diff(traj, n=3, axis=0)).max())


def step_profile(trajectory: np.ndarray) -> dict[str, float]:
    """first_step_ratio, last_step_ratio and joint_step_cv of a (T, 7) trajectory [rad] (see the module
    docstring); NaN when the trajectory does not move (mean joint step 0)."""
    steps = np.linalg.norm(np.diff(np.asarray(trajectory, dtype=np.float64), axis=0), axis=1)
    mean = float(steps.mean()) if steps.size else 0.0
    if not mean > 0:
        return {"first_step_ratio": float("nan"), "last_step_ratio": float("nan"), "joint_step_cv": float("nan")}
    return {"first_step_ratio": float(steps[0] / mean), "last_step_ratio": float(steps[-1] / mean),
            "joint_step_cv": float(steps.std() / mean)}


def pose_errors(T_ee_in_base: np.ndarray, T_target_in_base: np.ndarray) -> tuple[float, float]:
    """Position error [m] (Euclidean) and orientation error [deg] between two poses (4, 4).

    The orientation error is the angle of the relative rotation R_eeᵀ R_target (the metric of
    Wunsch, Winkler & Hirzinger 1997 used by MπNets), in [0°, 180°].
    """
    pos = float(np.linalg.norm(T_ee_in_base[:3, 3] - T_target_in_base[:3, 3]))
    ang = float(np.degrees(rotation_angle(T_ee_in_base[:3, :3], T_target_in_base[:3, :3])))
    return pos, ang


def hand_rotation_deg(rotations: np.ndarray) -> float:
    """Hand rotation travelled [deg]: the sum of the geodesic angles between successive
    orientations, `rotations` (T, 3, 3) (e.g. the `right_gripper` frames of a trajectory)."""
    return float(np.degrees(rotation_angle(rotations[:-1], rotations[1:])).sum())


def trajectory_metrics(
    trajectory: np.ndarray,
    target_pose: np.ndarray | None,
    *,
    dt: float = PAPER_DT,
    ee_poses: np.ndarray | None = None,
    duration_s: float | None = None,
) -> dict[str, float]:
    """The index's metric columns for a (T, 7) trajectory [rad] and a target `T_target_in_base` (4, 4).

    Args:
        trajectory: (T, 7) joint positions [rad], T ≥ 2.
        target_pose: (4, 4) requested `right_gripper` pose, or None (errors are then NaN).
        dt: time between steps [s] for SPARC (the paper's 0.08 s by default).
        ee_poses: (T, 4, 4) precomputed `right_gripper` poses, to save an FK call.
        duration_s: the trajectory's time span [s] from the retimer (SmoothedPath.duration_s);
            None records NaN.

    Returns:
        dict with the keys of :data:`METRIC_KEYS`: ee_path_length_m [m], ee_rotation_deg [deg]
        (sum of the angles between successive EE orientations), sparc_joint, sparc_ee,
        final_position_error_m [m], final_rotation_error_deg [deg], max_jerk [rad], duration_s [s],
        ee_rotation_excess_deg [deg], first_step_ratio, last_step_ratio, joint_step_cv.
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 7 or traj.shape[0] < 2:
        raise ValueError(f"trajectory must have shape (T >= 2, 7), got {traj.shape}")
    poses = eef_pose(traj) if ee_poses is None else np.asarray(ee_poses, dtype=np.float64)
    pos = poses[:, :3, 3]
    rot = poses[:, :3, :3]
    travelled = hand_rotation_deg(rot)
    direct = float(np.degrees(rotation_angle(rot[0], rot[-1])))
    out = {
        "ee_path_length_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()),
        "ee_rotation_deg": travelled,
        "sparc_joint": sparc(joint_speed(traj, dt), dt),
        "sparc_ee": sparc(ee_speed(pos, dt), dt),
        "final_position_error_m": float("nan"),
        "final_rotation_error_deg": float("nan"),
        "max_jerk": max_jerk(traj),
        "duration_s": float("nan") if duration_s is None else float(duration_s),
        "ee_rotation_excess_deg": max(0.0, travelled - direct),
        **step_profile(traj),
    }
    if target_pose is not None:
        p, a = pose_errors(poses[-1], np.asarray(target_pose, dtype=np.float64))
        out["final_position_error_m"] = p
        out["final_rotation_error_deg"] = a
    return out


def empty_metrics() -> dict[str, float]:
    """Metrics of an outcome without a trajectory: every key NaN."""
    return {k: float("nan") for k in METRIC_KEYS}


def is_smooth_paper(sparc_joint: float, sparc_ee: float) -> bool:
    """The paper's "smooth": both SPARC values below −1.6 (see the module docstring: inverted)."""
    return bool(sparc_joint < PAPER_SMOOTH_THRESHOLD and sparc_ee < PAPER_SMOOTH_THRESHOLD)
