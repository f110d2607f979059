"""Collision-aware cubic-spline smoothing and retiming of a joint-space path to 50 steps.

Shared by both experts. Input: a path of joint configurations (N, 7) [rad] (a shortcut planner
path, or a dense controller rollout). Output: :class:`SmoothedPath` with 50 configurations evenly
spaced in time that respect the Panda's velocity and acceleration limits.

Method:
 1. Drop repeated configurations; parametrise the knots by normalised cumulative chord length
    u ∈ [0, 1] and fit a natural cubic spline c(u) through them (:class:`scipy.interpolate.CubicSpline`).
    Paths with more than `max_knots` knots are resampled along their polyline first.
 2. Collision awareness: the *continuous* spline is checked, not only the 50 outputs: c(u) is
    evaluated on a grid fine enough that successive configurations differ by at most
    `collision_resolution_rad` per joint (3° by default) and the whole grid goes to `is_valid` in one
    batched call. If the spline leaves the valid set, the knots are densified along the input
    polyline (each segment halved, up to `max_refinements` times), which pulls the spline onto the
    polyline; if that still fails, the polyline itself is used ("linear", stopping at each vertex).
 3. Curvature warp (``curvature_warp``): the curve is re-parametrised so that bends get more of
    the parameter range (see :func:`_warp_by_curvature`), which slows the motion through corners
    and keeps the third differences of the 50 outputs small.
 4. Retiming: a minimum-jerk time scaling s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ along the curve (zero velocity
    and acceleration at both ends). With q(t) = c(s(t / T)) the joint velocity scales as 1/T and the
    acceleration as 1/T², so the shortest duration T that keeps |q̇| ≤ v_max and |q̈| ≤ a_max on a
    dense τ grid is found in closed form: T = max(max|c′ s′| / v_max, sqrt(max|c″ s′² + c′ s″| / a_max)).
    The 50 outputs are c(s(τ_k)) at τ_k = k / 49 (evenly spaced in time, dt = T / 49).

Everything is deterministic: the same path gives the same trajectory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from robot.constants import ACCELERATION_LIMITS, VELOCITY_LIMITS

#: A batched validity test: (B, 7) configurations [rad] -> bool (B,) True where valid.
ValidityFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class SmoothingConfig:
    """Settings of :func:`smooth_path`."""

    # number of output steps, evenly spaced in time
    steps: int = 50
    # largest joint step [rad] between two configurations checked along the spline (3°)
    collision_resolution_rad: float = float(np.radians(3.0))
    # how many times the knots may be densified when the spline collides
    max_refinements: int = 3
    # paths with more knots than this are resampled along their polyline before fitting
    max_knots: int = 200
    # fraction of VELOCITY_LIMITS / ACCELERATION_LIMITS that the retimed trajectory may use
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    # τ grid used to find the duration (velocity/acceleration maxima)
    timing_samples: int = 2000
    # re-parametrise the curve so that time is spent where it bends (slower through corners)
    curvature_warp: bool = True
    # samples of the re-parametrised curve (knots of the warped spline)
    warp_samples: int = 400

    def __post_init__(self) -> None:
        if self.steps < 4:
            raise ValueError(f"steps must be >= 4, got {self.steps!r}")
        if not 0 < self.collision_resolution_rad <= 0.5:
            raise ValueError(f"collision_resolution_rad must be in (0, 0.5], got {self.collision_resolution_rad!r}")
        if self.max_refinements < 0:
            raise ValueError(f"max_refinements must be >= 0, got {self.max_refinements!r}")
        if self.max_knots < 2:
            raise ValueError(f"max_knots must be >= 2, got {self.max_knots!r}")
        for name in ("velocity_scale", "acceleration_scale"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {v!r}")
        if self.warp_samples < 20:
            raise ValueError(f"warp_samples must be >= 20, got {self.warp_samples!r}")
        if self.timing_samples < 100:
            raise ValueError(f"timing_samples must be >= 100, got {self.timing_samples!r}")


@dataclass(frozen=True)
class SmoothedPath:
    """Result of :func:`smooth_path`.

    Attributes:
        trajectory: (steps, 7) [rad], evenly spaced in time.
        duration_s: total duration T [s] of the retimed trajectory (dt = T / (steps − 1)).
        method: "spline" (first fit valid), "refined" (valid after densifying knots), "linear"
            (the polyline, stopping at each vertex) or "unchecked" (no validity test given).
        refinements: number of knot densifications used.
        valid: False when even the polyline failed `is_valid` (the caller should reject it).
    """

    trajectory: np.ndarray
    duration_s: float
    method: str
    refinements: int
    valid: bool


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-jerk time scaling s(τ) and its first two derivatives, τ ∈ [0, 1]."""
    t = np.asarray(tau, dtype=np.float64)
    s = t**3 * (10 - 15 * t + 6 * t**2)
    ds = 30 * t**2 * (1 - t) ** 2
    dds = 60 * t * (1 - t) * (1 - 2 * t)
    return s, ds, dds


def dedupe(path: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Drop configurations that repeat the previous one (max joint difference ≤ tol)."""
    path = np.asarray(path, dtype=np.float64)
    if path.shape[0] < 2:
        return path
    keep = np.ones(path.shape[0], dtype=bool)
    keep[1:] = np.abs(np.diff(path, axis=0)).max(axis=1) > tol
    out = path[keep]
    if out.shape[0] == 1:  # everything equal
        return out
    # keep the exact last configuration (the goal)
    out[-1] = path[-1]
    return out


def chord_params(path: np.ndarray) -> np.ndarray:
    """Normalised cumulative chord length u (N,) of a path (N, 7), u[0] = 0, u[-1] = 1."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    return u / u[-1]


def resample_polyline(path: np.ndarray, n: int) -> np.ndarray:
    """`n` configurations evenly spaced in chord length along the polyline `path` (N, 7)."""
    path = dedupe(path)
    if path.shape[0] == 1:
        return np.repeat(path, n, axis=0)
    u = chord_params(path)
    grid = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(grid, u, path[:, j]) for j in range(path.shape[1])], axis=1)


def densify(path: np.ndarray, times: int) -> np.ndarray:
    """Halve every segment of the polyline `times` times (2^times pieces per segment)."""
    for _ in range(times):
        mid = 0.5 * (path[:-1] + path[1:])
        out = np.empty((path.shape[0] + mid.shape[0], path.shape[1]))
        out[0::2] = path
        out[1::2] = mid
        path = out
    return path


#: A polyline certificate: (N, 7) configurations [rad] -> True when the straight segments between them
#: are proven free (robot.collision.certify.SphereCertifier).
CertifyFn = Callable[[np.ndarray], bool]


def _grid_ok(q: np.ndarray, is_valid: ValidityFn, certify: CertifyFn | None) -> bool:
    return bool(np.all(is_valid(q))) and (certify is None or bool(certify(q)))


def _check_curve(curve: Callable[[np.ndarray], np.ndarray], length_bound: float, res: float, is_valid: ValidityFn,
                 certify: CertifyFn | None = None) -> bool:
    """True when the curve c(u), u ∈ [0, 1], is valid on a grid with joint steps ≤ `res` (and, with
    `certify`, the polyline through that grid is certified free)."""
    n = max(2, int(np.ceil(length_bound / res)) + 1)
    for _ in range(6):
        u = np.linspace(0.0, 1.0, n)
        q = curve(u)
        step = np.abs(np.diff(q, axis=0)).max()
        if step <= res:
            return _grid_ok(q, is_valid, certify)
        n = int(np.ceil(n * step / res * 1.05)) + 1
    return _grid_ok(q, is_valid, certify)  # pragma: no cover - the grid converges in one or two rounds


def _spline(knots: np.ndarray) -> CubicSpline:
    u = chord_params(knots)
    bc = "natural" if knots.shape[0] > 2 else "not-a-knot"
    return CubicSpline(u, knots, axis=0, bc_type=bc)


def _duration(dc: np.ndarray, ddc: np.ndarray, ds: np.ndarray, dds: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> float:
    """Shortest T with |c′ s′| / T ≤ vmax and |c″ s′² + c′ s″| / T² ≤ amax on the grid."""
    vel = np.abs(dc * ds[:, None]) / vmax
    acc = np.abs(ddc * (ds**2)[:, None] + dc * dds[:, None]) / amax
    t = max(float(vel.max()), float(np.sqrt(acc.max())))
    return max(t * 1.001, 1e-3)


def _warp_by_curvature(spline: CubicSpline, config: SmoothingConfig) -> CubicSpline:
    """The same curve re-parametrised by σ ∝ ∫ ‖c′‖ · max(1 / v̄, sqrt(κ / ā)) du.

    κ = ‖c″‖ / ‖c′‖² is the curvature of the joint-space curve, v̄ and ā the smallest velocity and
    acceleration limits: the speed a corner allows under the centripetal bound κ v² ≤ ā sets how
    much parameter (and so time and output samples) it gets. The minimum-jerk scaling is then
    applied in σ, which slows the motion through bends instead of only at the ends.
    """
    u = np.linspace(0.0, 1.0, config.warp_samples)
    d1, d2 = spline(u, 1), spline(u, 2)
    speed = np.linalg.norm(d1, axis=1)
    kappa = np.linalg.norm(d2, axis=1) / np.maximum(speed**2, 1e-12)
    vbar = float(VELOCITY_LIMITS.min() * config.velocity_scale)
    abar = float(ACCELERATION_LIMITS.min() * config.acceleration_scale)
    density = speed * np.maximum(1.0 / vbar, np.sqrt(kappa / abar))
    sigma = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(u))])
    if not sigma[-1] > 0:
        return spline
    sigma /= sigma[-1]
    keep = np.concatenate([[True], np.diff(sigma) > 1e-12])
    return CubicSpline(sigma[keep], spline(u[keep]), axis=0, bc_type="natural")


def _retime_spline(spline: CubicSpline, config: SmoothingConfig) -> tuple[np.ndarray, float]:
    vmax = VELOCITY_LIMITS * config.velocity_scale
    amax = ACCELERATION_LIMITS * config.acceleration_scale
    tau = np.linspace(0.0, 1.0, config.timing_samples)
    s, ds, dds = min_jerk(tau)
    T = _duration(spline(s, 1), spline(s, 2), ds, dds, vmax, amax)
    s_out, _, _ = min_jerk(np.linspace(0.0, 1.0, config.steps))
    return spline(s_out), T


def _retime_linear(knots: np.ndarray, config: SmoothingConfig) -> tuple[np.ndarray, float]:
    """Polyline retimed with a minimum-jerk scaling per segment (stopping at each vertex)."""
    vmax = VELOCITY_LIMITS * config.velocity_scale
    amax = ACCELERATION_LIMITS * config.acceleration_scale
    delta = np.abs(np.diff(knots, axis=0))  # (S, 7)
    # min-jerk peaks: |s′| = 1.875, |s″| = 5.7735 (per unit duration)
    t_seg = np.maximum((1.875 * delta / vmax).max(axis=1), np.sqrt((5.7735 * delta / amax).max(axis=1)))
    t_seg = np.maximum(t_seg * 1.001, 1e-6)
    bounds = np.concatenate([[0.0], np.cumsum(t_seg)])
    T = float(bounds[-1])
    t = np.linspace(0.0, T, config.steps)
    idx = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(t_seg) - 1)
    tau = np.clip((t - bounds[idx]) / t_seg[idx], 0.0, 1.0)
    s, _, _ = min_jerk(tau)
    traj = knots[idx] + s[:, None] * (knots[idx + 1] - knots[idx])
    traj[-1] = knots[-1]
    return traj, T


def smooth_path(
    path: np.ndarray,
    *,
    is_valid: ValidityFn | None = None,
    config: SmoothingConfig | None = None,
    certify: CertifyFn | None = None,
) -> SmoothedPath:
    """Fit, check and retime a joint-space path; see the module docstring.

    Args:
        path: (N, 7) configurations [rad], N ≥ 1, from start to goal.
        is_valid: batched validity test ((B, 7) -> bool (B,)) applied along the continuous
            spline; None skips the collision awareness (method "unchecked").
        config: :class:`SmoothingConfig`.
        certify: with `is_valid`, a polyline certificate (robot.collision.certify.SphereCertifier,
            the verification's rule in sphere form): the checked grid *and* the 50-step output
            polyline, which is what verification certifies, must pass it; a spline whose output
            fails is refined like one that collides.

    Returns:
        :class:`SmoothedPath` whose trajectory starts at path[0] and ends at path[-1].
    """
    config = config or SmoothingConfig()
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 7 or path.shape[0] < 1:
        raise ValueError(f"path must have shape (N >= 1, 7), got {path.shape}")
    knots = dedupe(path)
    if knots.shape[0] == 1:
        traj = np.repeat(knots, config.steps, axis=0)
        ok = True if is_valid is None else bool(np.all(is_valid(knots)))
        return SmoothedPath(traj, 0.0, "spline" if is_valid is not None else "unchecked", 0, ok)
    if knots.shape[0] > config.max_knots:
        knots = resample_polyline(knots, config.max_knots)
    # a bound on the per-joint length of the curve (spline overshoot is caught by the grid refinement)
    length_bound = float(np.abs(np.diff(knots, axis=0)).sum(axis=0).max())
    res = config.collision_resolution_rad
    for k in range(config.max_refinements + 1):
        dense = densify(knots, k)
        spline = _spline(dense)
        if is_valid is None or _check_curve(spline, length_bound, res, is_valid, certify):
            timed = _warp_by_curvature(spline, config) if config.curvature_warp else spline
            if timed is not spline and is_valid is not None and not _check_curve(timed, length_bound, res, is_valid, certify):
                timed = spline  # the warped spline interpolates the checked one; keep it only if it is valid too
            traj, T = _retime_spline(timed, config)
            traj[0], traj[-1] = path[0], path[-1]
            if is_valid is not None and certify is not None and not certify(traj):
                continue  # the stored polyline cuts a corner the spline did not: refine
            method = "unchecked" if is_valid is None else ("spline" if k == 0 else "refined")
            return SmoothedPath(traj, T, method, k, True)
    traj, T = _retime_linear(knots, config)
    traj[0], traj[-1] = path[0], path[-1]
    ok = _check_polyline(knots, res, is_valid, certify)
    return SmoothedPath(traj, T, "linear", config.max_refinements, ok)


def _check_polyline(knots: np.ndarray, res: float, is_valid: ValidityFn, certify: CertifyFn | None = None) -> bool:
    if is_valid is None:
        return True
    return _grid_ok(interpolate_path(knots, res), is_valid, certify)


def interpolate_path(path: np.ndarray, resolution_rad: float) -> np.ndarray:
    """The polyline `path` (N, 7) sampled so that successive configurations differ by ≤ resolution per joint.

    Vectorised: every segment i is cut into n_i = ceil(max_j |Δq_ij| / resolution) pieces.
    Returns (M, 7) including every vertex.
    """
    path = np.asarray(path, dtype=np.float64)
    if path.shape[0] < 2:
        return path.copy()
    delta = np.diff(path, axis=0)
    n = np.maximum(1, np.ceil(np.abs(delta).max(axis=1) / resolution_rad).astype(np.int64))
    seg = np.repeat(np.arange(len(n)), n)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    frac = (np.arange(n.sum()) - np.repeat(start, n)) / np.repeat(n, n)
    out = path[seg] + frac[:, None] * delta[seg]
    return np.concatenate([out, path[-1:]], axis=0)
