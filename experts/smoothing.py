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
 3. Curvature warp (``curvature_warp``, min_jerk only): the curve is re-parametrised so that bends
    get more of the parameter range (see :func:`_warp_by_curvature`), which slows the motion through
    corners and keeps the third differences of the 50 outputs small.
 4. Retiming, picked by name (``SmoothingConfig.retiming``, :data:`RETIMERS`):

    - ``"toppra"`` (default, the reference's "consistent configuration-space velocity profile"):
      the time-optimal path parameterisation of the curve under the Panda's joint velocity and
      acceleration limits (:mod:`toppra`, TOPP-RA by reachability analysis, Pham & Pham 2018),
      rest to rest. The result runs at near-constant speed between short acceleration and
      deceleration ramps, slowing only where a limit binds (corners). The curve is used as it is
      (no curvature warp: TOPP is invariant to the parameterisation and slows through bends itself).
      The full limits are used by default: the time-optimal profile is short, so dt = T / 49 is
      small and the 50-step third differences stay well below the verifier's 0.15 rad (lower than
      with min_jerk on the same paths, docs/reference-differences.md). ``toppra_acceleration_scale``
      is a margin knob should a robot need softer ramps (smaller values lengthen the ramps and
      *lower* the first-step ratio). A short move that never reaches a speed limit (a triangle in
      path speed: first step ≈ 2/49 of the mean step) is retimed with a speed cap below its peak
      so that it cruises between short ramps (the cruise rule of :func:`_toppra`). Should TOPP-RA
      fail on a curve, the minimum-jerk retiming is used and ``SmoothedPath.retiming`` says so.
      The polyline fallback ("linear") stops at each vertex; each straight segment gets its
      time-optimal profile in closed form (:func:`_retime_linear`).
    - ``"min_jerk"``: a minimum-jerk time scaling s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ along the (curvature
      warped) curve, zero velocity and acceleration at both ends. With q(t) = c(s(t / T)) the joint
      velocity scales as 1/T and the acceleration as 1/T², so the shortest duration T that keeps
      |q̇| ≤ v_max and |q̈| ≤ a_max on a dense τ grid is found in closed form:
      T = max(max|c′ s′| / v_max, sqrt(max|c″ s′² + c′ s″| / a_max)). Its first and last steps are
      ≈ 0 (a rest-to-rest bell).

    The 50 outputs are q(t_k) at t_k = k T / 49 (evenly spaced in time, dt = T / 49). The stored
    duration T is stretched, if needed, until the finite differences of the 50 outputs respect the
    limits exactly (|Δq| / dt ≤ v_max, |Δ²q| / dt² ≤ a_max): a uniform time stretch leaves the 50
    configurations unchanged, so users recover velocities from (trajectory, duration_s) alone.

Everything is deterministic: the same path gives the same trajectory.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from robot.constants import ACCELERATION_LIMITS, VELOCITY_LIMITS

if TYPE_CHECKING:  # scipy.interpolate is imported where a spline is made: the job driver imports
    from scipy.interpolate import CubicSpline  # SmoothingConfig (≈ 0.5 CPU-s of scipy) and never smooths

#: A batched validity test: (B, 7) configurations [rad] -> bool (B,) True where valid.
ValidityFn = Callable[[np.ndarray], np.ndarray]

#: Retimers selectable by ``SmoothingConfig.retiming`` (see the module docstring).
RETIMERS: tuple[str, ...] = ("toppra", "min_jerk")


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
    # time parameterisation, one of RETIMERS: "toppra" (time-optimal under the limits, near-constant
    # speed between short ramps) or "min_jerk" (rest-to-rest bell, first/last steps ≈ 0)
    retiming: str = "toppra"
    # toppra only: extra factor on the acceleration limits (a softer-ramp margin; longer ramps, smaller
    # first steps); 1.0 = time-optimal at the full limits, whose third differences are already small
    toppra_acceleration_scale: float = 1.0
    # toppra only: path grid intervals of the reachability analysis (constraints hold at the grid)
    toppra_gridpoints: int = 100
    # toppra only, the cruise rule (see _toppra): a profile whose first or last step is shorter than this
    # share of the mean step (a move that never cruises) is retimed with the speed capped at
    # toppra_cruise_fraction of the peak it reached, up to toppra_max_slowdowns times; 0 disables
    toppra_min_end_step_ratio: float = 0.05
    toppra_cruise_fraction: float = 0.5
    toppra_max_slowdowns: int = 2
    # τ grid used to find the duration (velocity/acceleration maxima; min_jerk only)
    timing_samples: int = 2000
    # min_jerk only: re-parametrise the curve so that time is spent where it bends (slower through corners)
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
        if self.retiming not in RETIMERS:
            raise ValueError(f"retiming must be one of {', '.join(RETIMERS)}, got {self.retiming!r}")
        if self.toppra_gridpoints < 10:
            raise ValueError(f"toppra_gridpoints must be >= 10, got {self.toppra_gridpoints!r}")
        if not 0 <= self.toppra_min_end_step_ratio < 1:
            raise ValueError(f"toppra_min_end_step_ratio must be in [0, 1), got {self.toppra_min_end_step_ratio!r}")
        if not 0 < self.toppra_cruise_fraction < 1:
            raise ValueError(f"toppra_cruise_fraction must be in (0, 1), got {self.toppra_cruise_fraction!r}")
        if self.toppra_max_slowdowns < 0:
            raise ValueError(f"toppra_max_slowdowns must be >= 0, got {self.toppra_max_slowdowns!r}")
        for name in ("velocity_scale", "acceleration_scale", "toppra_acceleration_scale"):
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
        retiming: the retimer that produced the timing ("toppra" or "min_jerk"; "min_jerk" also
            when toppra was asked for but failed on the curve).
    """

    trajectory: np.ndarray
    duration_s: float
    method: str
    refinements: int
    valid: bool
    retiming: str = "min_jerk"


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
    from scipy.interpolate import CubicSpline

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
    from scipy.interpolate import CubicSpline

    return CubicSpline(sigma[keep], spline(u[keep]), axis=0, bc_type="natural")


def _limits(config: SmoothingConfig, toppra: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(v_max (7,) [rad/s], a_max (7,) [rad/s²]) the retimer works with."""
    vmax = VELOCITY_LIMITS * config.velocity_scale
    amax = ACCELERATION_LIMITS * config.acceleration_scale
    if toppra:
        amax = amax * config.toppra_acceleration_scale
    return vmax, amax


def consistent_duration(traj: np.ndarray, duration: float, config: SmoothingConfig) -> float:
    """`duration` [s], stretched (if needed) until the 50 outputs' finite differences respect the limits.

    With dt = T / (steps − 1): |Δq| / dt ≤ v_max and |Δ²q| / dt² ≤ a_max (the configured limits).
    A uniform time stretch by k divides velocities by k and accelerations by k², and leaves the
    sampled configurations unchanged, so only the duration grows.
    """
    if not duration > 0 or traj.shape[0] < 3:
        return float(duration)
    vmax, amax = _limits(config)
    dt = duration / (traj.shape[0] - 1)
    rv = float((np.abs(np.diff(traj, axis=0)) / (vmax * dt)).max())
    ra = float((np.abs(np.diff(traj, n=2, axis=0)) / (amax * dt * dt)).max())
    return float(duration * max(1.0, rv, np.sqrt(ra)))


class _SplinePath:
    """A scipy spline c(u), u ∈ [0, 1], as a toppra geometric path (the curve that was collision-checked)."""

    def __init__(self, spline: Callable[..., np.ndarray]):
        self._spline = spline

    def __call__(self, path_positions, order: int = 0) -> np.ndarray:
        return self._spline(np.asarray(path_positions, dtype=np.float64), order)

    @property
    def dof(self) -> int:
        return 7

    @property
    def path_interval(self) -> np.ndarray:
        return np.array([0.0, 1.0])

    @property
    def waypoints(self):
        return None

    def eval(self, s):
        return self(s, 0)

    def evald(self, s):
        return self(s, 1)

    def evaldd(self, s):
        return self(s, 2)


class _DeferredPyplot(types.ModuleType):
    """Stands in for matplotlib.pyplot inside toppra (`_import_toppra`): the real module is imported
    on the first attribute asked for (only toppra's plotting helpers ask)."""

    def __getattr__(self, name: str):
        import importlib

        return getattr(importlib.import_module("matplotlib.pyplot"), name)


def _import_toppra():
    """(toppra.algorithm, toppra.constraint), without importing matplotlib.

    toppra.algorithm imports matplotlib.pyplot at module level for its plotting helpers: ≈ 0.3 CPU-s
    in every solver process, none of which plots. While toppra is imported for the first time
    (and matplotlib is not imported yet), `matplotlib` and `matplotlib.pyplot` in sys.modules are
    placeholders; they are removed right after, so toppra keeps a `_DeferredPyplot` (the real
    pyplot on first use) and any later `import matplotlib.pyplot` is the real one.
    """
    if "toppra.algorithm" not in sys.modules and "matplotlib" not in sys.modules:
        placeholders = {"matplotlib": types.ModuleType("matplotlib"),
                        "matplotlib.pyplot": _DeferredPyplot("matplotlib.pyplot")}
        placeholders["matplotlib"].pyplot = placeholders["matplotlib.pyplot"]
        sys.modules.update(placeholders)
        try:
            import toppra.algorithm  # noqa: F401
        finally:
            for name, module in placeholders.items():
                if sys.modules.get(name) is module:
                    del sys.modules[name]
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    return algo, constraint


def warm_up() -> None:
    """Import what retiming uses (toppra, and scipy.interpolate through it; `_import_toppra`), so
    that an expert's warm-up pays it and no solve's clock does."""
    _import_toppra()


def _toppra_solve(path: _SplinePath, vmax: np.ndarray, amax: np.ndarray, gridpoints: int):
    """toppra's rest-to-rest time-optimal parameterisation of `path` under |q̇| ≤ vmax, |q̈| ≤ amax
    (constraints on `gridpoints` + 1 path points, interpolation discretisation): the timed path
    (callable q(t), q̇(t) by order) or None when TOPP-RA finds none."""
    import logging

    algo, constraint = _import_toppra()

    # quiet without toppra.setup_logging, which adds a handler on every call; a failed
    # parameterisation is handled by the caller (min_jerk fallback), not reported by toppra
    logging.getLogger("toppra").setLevel(logging.ERROR)
    velocity = constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1))
    accel = constraint.JointAccelerationConstraint(
        np.stack([-amax, amax], axis=1), discretization_scheme=constraint.DiscretizationType.Interpolation)
    instance = algo.TOPPRA([velocity, accel], path, gridpoints=np.linspace(0.0, 1.0, gridpoints + 1),
                           parametrizer="ParametrizeConstAccel")
    try:
        timed = instance.compute_trajectory(0.0, 0.0)
    except Exception:  # noqa: BLE001 - toppra raises plain exceptions on degenerate curves: fall back
        return None
    if timed is None or not (np.isfinite(float(timed.duration)) and float(timed.duration) > 0):
        return None
    return timed


def _end_step_ratio(traj: np.ndarray) -> float:
    """min(first, last) joint step ‖Δq‖ divided by the mean step of a (steps, 7) trajectory."""
    steps = np.linalg.norm(np.diff(traj, axis=0), axis=1)
    mean = steps.mean()
    return float(min(steps[0], steps[-1]) / mean) if mean > 0 else 1.0


def _toppra(curve: Callable[..., np.ndarray], config: SmoothingConfig, steps: int) -> tuple[np.ndarray, float] | None:
    """Time-optimal rest-to-rest retiming of c(u), u ∈ [0, 1], sampled at `steps` times evenly in
    [0, T]; None when TOPP-RA finds no parameterisation (the caller falls back to min_jerk).

    Cruise rule: a short move may never reach a speed limit (accelerate then decelerate, a
    triangle in path speed); sampled at 49 equal steps its first step is only ≈ 2/49 of the mean
    step. When min(first, last) step < ``toppra_min_end_step_ratio`` × mean step, the velocity
    limits are capped at ``toppra_cruise_fraction`` of the peak joint-speed ratio the profile
    reached and the curve is retimed again (up to ``toppra_max_slowdowns`` times), so the motion
    cruises between short ramps (a triangle becomes a trapezoid; a straight move takes 25 % longer
    with the default 0.5). The profile with the largest end-step ratio is kept.
    """
    vmax, amax = _limits(config, toppra=True)
    path = _SplinePath(curve)  # toppra duck-types its paths (AbstractGeometricPath's interface)
    best: tuple[np.ndarray, float] | None = None
    best_ratio = -1.0
    for _ in range(1 + config.toppra_max_slowdowns):
        timed = _toppra_solve(path, vmax, amax, config.toppra_gridpoints)
        if timed is None:
            break
        T = float(timed.duration)
        traj = np.asarray(timed(np.linspace(0.0, T, steps)), dtype=np.float64)
        if not np.all(np.isfinite(traj)):
            break
        ratio = _end_step_ratio(traj)
        if ratio > best_ratio:
            best, best_ratio = (traj, T), ratio
        if best_ratio >= config.toppra_min_end_step_ratio:
            break
        peak = float((np.abs(np.asarray(timed(np.linspace(0.0, T, 4 * steps), 1))) / vmax).max())
        if not peak > 0:
            break
        vmax = vmax * min(1.0, peak) * config.toppra_cruise_fraction
    return best


def _retime_min_jerk(spline: CubicSpline, config: SmoothingConfig) -> tuple[np.ndarray, float]:
    vmax, amax = _limits(config)
    tau = np.linspace(0.0, 1.0, config.timing_samples)
    s, ds, dds = min_jerk(tau)
    T = _duration(spline(s, 1), spline(s, 2), ds, dds, vmax, amax)
    s_out, _, _ = min_jerk(np.linspace(0.0, 1.0, config.steps))
    return spline(s_out), T


def _retime_spline(spline: CubicSpline, config: SmoothingConfig) -> tuple[np.ndarray, float, str]:
    """(trajectory (steps, 7), duration T [s], retimer used) of the curve c(u) by ``config.retiming``."""
    if config.retiming == "toppra":
        out = _toppra(spline, config, config.steps)
        if out is not None:
            return out[0], out[1], "toppra"
    traj, T = _retime_min_jerk(spline, config)
    return traj, T, "min_jerk"


def _retime_linear(knots: np.ndarray, config: SmoothingConfig) -> tuple[np.ndarray, float, str]:
    """Polyline retimed segment by segment, stopping at each vertex (the path has corners there).

    min_jerk: a minimum-jerk scaling per segment. toppra: each straight segment a + s d, s ∈ [0, 1],
    gets its time-optimal rest-to-rest profile under the box limits, which for a straight line is
    known in closed form (what TOPP-RA finds on it; tests/experts/test_smoothing.py compares the two):
    path-speed limit ṡ_max = min_j v_j / |d_j|, acceleration s̈_max = min_j a_j / |d_j|, a trapezoid in
    ṡ (a triangle when 1 < ṡ_max² / s̈_max). All segments at once, no loop; the 50 outputs are
    sampled evenly over the sum of the segment times.
    """
    delta = np.diff(knots, axis=0)  # (S, 7)
    mag = np.maximum(np.abs(delta), 1e-12)
    if config.retiming == "toppra":
        vmax, amax = _limits(config, toppra=True)
        sd_max = (vmax / mag).min(axis=1)  # (S,) path-speed limit
        sdd_max = (amax / mag).min(axis=1)  # (S,) path-acceleration limit
        peak = np.minimum(sd_max, np.sqrt(sdd_max))  # cruise speed, or the triangle's peak
        t_acc = peak / sdd_max
        s_acc = 0.5 * sdd_max * t_acc**2
        t_seg = 2.0 * t_acc + (1.0 - 2.0 * s_acc) / peak
        bounds = np.concatenate([[0.0], np.cumsum(t_seg)])
        T = float(bounds[-1])
        t = np.linspace(0.0, T, config.steps)
        idx = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(t_seg) - 1)
        tl = np.clip(t - bounds[idx], 0.0, t_seg[idx])  # time within the segment
        a_i, p_i, ta_i, sa_i, T_i = sdd_max[idx], peak[idx], t_acc[idx], s_acc[idx], t_seg[idx]
        s = np.where(tl < ta_i, 0.5 * a_i * tl**2,
                     np.where(tl > T_i - ta_i, 1.0 - 0.5 * a_i * (T_i - tl) ** 2, sa_i + p_i * (tl - ta_i)))
        traj = knots[idx] + np.clip(s, 0.0, 1.0)[:, None] * delta[idx]
        traj[-1] = knots[-1]
        return traj, T, "toppra"
    vmax, amax = _limits(config)
    delta = np.abs(delta)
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
    return traj, T, "min_jerk"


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
        return SmoothedPath(traj, 0.0, "spline" if is_valid is not None else "unchecked", 0, ok, config.retiming)
    if knots.shape[0] > config.max_knots:
        knots = resample_polyline(knots, config.max_knots)
    # a bound on the per-joint length of the curve (spline overshoot is caught by the grid refinement)
    length_bound = float(np.abs(np.diff(knots, axis=0)).sum(axis=0).max())
    res = config.collision_resolution_rad
    for k in range(config.max_refinements + 1):
        dense = densify(knots, k)
        spline = _spline(dense)
        if is_valid is None or _check_curve(spline, length_bound, res, is_valid, certify):
            warp = config.curvature_warp and config.retiming == "min_jerk"
            timed = _warp_by_curvature(spline, config) if warp else spline
            if timed is not spline and is_valid is not None and not _check_curve(timed, length_bound, res, is_valid, certify):
                timed = spline  # the warped spline interpolates the checked one; keep it only if it is valid too
            traj, T, retimer = _retime_spline(timed, config)
            traj[0], traj[-1] = path[0], path[-1]
            if is_valid is not None and certify is not None and not certify(traj):
                continue  # the stored polyline cuts a corner the spline did not: refine
            method = "unchecked" if is_valid is None else ("spline" if k == 0 else "refined")
            return SmoothedPath(traj, consistent_duration(traj, T, config), method, k, True, retimer)
    traj, T, retimer = _retime_linear(knots, config)
    traj[0], traj[-1] = path[0], path[-1]
    ok = _check_polyline(knots, res, is_valid, certify)
    return SmoothedPath(traj, consistent_duration(traj, T, config), "linear", config.max_refinements, ok, retimer)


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
