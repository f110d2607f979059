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


def pose_errors(T_ee_in_base: np.ndarray, T_target_in_base: np.ndarray) -> tuple[float, float]:
    """Position error [m] (Euclidean) and orientation error [deg] between two poses (4, 4).

    The orientation error is the angle of the relative rotation R_eeᵀ R_target (the metric of
    Wunsch, Winkler & Hirzinger 1997 used by MπNets), in [0°, 180°].
    """
    pos = float(np.linalg.norm(T_ee_in_base[:3, 3] - T_target_in_base[:3, 3]))
    ang = float(np.degrees(rotation_angle(T_ee_in_base[:3, :3], T_target_in_base[:3, :3])))
    return pos, ang


def trajectory_metrics(
    trajectory: np.ndarray,
    target_pose: np.ndarray | None,
    *,
    dt: float = PAPER_DT,
    ee_poses: np.ndarray | None = None,
) -> dict[str, float]:
    """The index's metric columns for a (T, 7) trajectory [rad] and a target `T_target_in_base` (4, 4).

    Args:
        trajectory: (T, 7) joint positions [rad], T ≥ 2.
        target_pose: (4, 4) requested `right_gripper` pose, or None (errors are then NaN).
        dt: time between steps [s] for SPARC (the paper's 0.08 s by default).
        ee_poses: (T, 4, 4) precomputed `right_gripper` poses, to save an FK call.

    Returns:
        dict with the keys of :data:`METRIC_KEYS`: ee_path_length_m [m], ee_rotation_deg [deg]
        (sum of the angles between successive EE orientations), sparc_joint, sparc_ee,
        final_position_error_m [m], final_rotation_error_deg [deg], max_jerk [rad].
    """
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != 7 or traj.shape[0] < 2:
        raise ValueError(f"trajectory must have shape (T >= 2, 7), got {traj.shape}")
    poses = eef_pose(traj) if ee_poses is None else np.asarray(ee_poses, dtype=np.float64)
    pos = poses[:, :3, 3]
    rot = poses[:, :3, :3]
    out = {
        "ee_path_length_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()),
        "ee_rotation_deg": float(np.degrees(rotation_angle(rot[:-1], rot[1:])).sum()),
        "sparc_joint": sparc(joint_speed(traj, dt), dt),
        "sparc_ee": sparc(ee_speed(pos, dt), dt),
        "final_position_error_m": float("nan"),
        "final_rotation_error_deg": float("nan"),
        "max_jerk": max_jerk(traj),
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
