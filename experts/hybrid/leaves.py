"""Leaf terms of the geometric fabric, compiled with numba (one scalar or one 3-vector per call).

Each leaf i is a task map x_i = φ_i(q) with Jacobian J_i, a metric m_i (scalar or isotropic) and a
force f_i in `m_i ẍ + f_i = 0`; :mod:`experts.hybrid.fabric` pulls them back to joint space. The
functions here are the task-space parts only (docs/derivations.md gives the equations):

* :func:`box_distance` / :func:`cylinder_distance`: signed distance [m] from a point to a primitive and
  its unit gradient (the outward surface normal at the closest point), base frame.
* :func:`barrier_leaf`: obstacle / joint-limit barrier on a distance x > 0: active only while
  approaching (ẋ < 0); metric m = λ w(x) / x with w(x) = (1 − x/x_c)² below the cut-off x_c, and the
  geometry ẍ = k ẋ² / x^p (pushes away, homogeneous of degree 2 in ẋ).
* :func:`attractor_leaf`: soft-normalised attractor ∇ψ = k tanh(α‖x‖) x/‖x‖ with the metric
  m(‖x‖) = (m_near − m_far) exp(−(‖x‖/σ)²) + m_far.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Distances below this are clamped when they divide [m].
MIN_DISTANCE = 1e-4


@njit(cache=True, inline="always")
def transform_point(t, local, out):  # pragma: no cover - compiled
    """out (3,) = T · local: the point `local` (3,) of a frame T (4, 4) (or (3, 4)) in the base frame."""
    for a in range(3):
        out[a] = t[a, 0] * local[0] + t[a, 1] * local[1] + t[a, 2] * local[2] + t[a, 3]


@njit(cache=True, inline="always")
def box_distance(p, center, rot, half, grad):  # pragma: no cover - compiled
    """Signed distance from p (3,) to a box (centre (3,), `R_box_in_base` (3, 3), half sides (3,)).

    Writes the unit gradient (base frame) into grad (3,); returns the distance [m] (< 0 inside).
    No allocation: this runs for every sphere-obstacle pair of every fabric step.
    """
    d0 = p[0] - center[0]
    d1 = p[1] - center[1]
    d2 = p[2] - center[2]
    l0 = rot[0, 0] * d0 + rot[1, 0] * d1 + rot[2, 0] * d2
    l1 = rot[0, 1] * d0 + rot[1, 1] * d1 + rot[2, 1] * d2
    l2 = rot[0, 2] * d0 + rot[1, 2] * d1 + rot[2, 2] * d2
    s0 = 1.0 if l0 >= 0 else -1.0
    s1 = 1.0 if l1 >= 0 else -1.0
    s2 = 1.0 if l2 >= 0 else -1.0
    qx = abs(l0) - half[0]
    qy = abs(l1) - half[1]
    qz = abs(l2) - half[2]
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    mx = max(qx, max(qy, qz))
    if mx > 0.0:
        ox = max(qx, 0.0)
        oy = max(qy, 0.0)
        oz = max(qz, 0.0)
        d = np.sqrt(ox * ox + oy * oy + oz * oz)
        g0 = s0 * ox / d
        g1 = s1 * oy / d
        g2 = s2 * oz / d
    else:
        d = mx
        if qx >= qy and qx >= qz:
            g0 = s0
        elif qy >= qz:
            g1 = s1
        else:
            g2 = s2
    for a in range(3):
        grad[a] = rot[a, 0] * g0 + rot[a, 1] * g1 + rot[a, 2] * g2
    return d


@njit(cache=True, inline="always")
def cylinder_distance(p, center, rot, radius, half_height, grad):  # pragma: no cover - compiled
    """Signed distance from p (3,) to a cylinder (axis = local z); unit gradient into grad (3,)."""
    d0 = p[0] - center[0]
    d1 = p[1] - center[1]
    d2 = p[2] - center[2]
    l0 = rot[0, 0] * d0 + rot[1, 0] * d1 + rot[2, 0] * d2
    l1 = rot[0, 1] * d0 + rot[1, 1] * d1 + rot[2, 1] * d2
    l2 = rot[0, 2] * d0 + rot[1, 2] * d1 + rot[2, 2] * d2
    rho = np.sqrt(l0 * l0 + l1 * l1)
    if rho > 1e-12:
        ux = l0 / rho
        uy = l1 / rho
    else:
        ux = 1.0
        uy = 0.0
    qr = rho - radius
    qz = abs(l2) - half_height
    sz = 1.0 if l2 >= 0 else -1.0
    gr = 0.0
    gz = 0.0
    if qr > 0.0 or qz > 0.0:
        orr = max(qr, 0.0)
        oz = max(qz, 0.0)
        d = np.sqrt(orr * orr + oz * oz)
        gr = orr / d
        gz = sz * oz / d
    else:
        if qr >= qz:
            d = qr
            gr = 1.0
        else:
            d = qz
            gz = sz
    g0 = gr * ux
    g1 = gr * uy
    for a in range(3):
        grad[a] = rot[a, 0] * g0 + rot[a, 1] * g1 + rot[a, 2] * gz
    return d


@njit(cache=True)
def barrier_leaf(x, xd, gain, power, metric, cutoff):  # pragma: no cover - compiled
    """Barrier on a distance x [m or rad] with rate xd: returns (m, f) of `m ẍ + f = 0`.

    Off (0, 0) when x ≥ cutoff or xd ≥ 0 (not approaching). Otherwise m = metric·w/x and
    f = −m·gain·xd²/x^power, i.e. the leaf geometry ẍ = gain·xd²/x^power.
    """
    if x >= cutoff or xd >= 0.0:
        return 0.0, 0.0
    xc = max(x, MIN_DISTANCE)
    w = (1.0 - x / cutoff) ** 2
    m = metric * w / xc
    f = -m * gain * xd * xd / xc**power
    return m, f


@njit(cache=True)
def attractor_leaf(r, gain, sharpness, m_far, m_near, sigma):  # pragma: no cover - compiled
    """Attractor on a displacement of norm r [m]: returns (m, s) with ∇ψ = s·x (s = k tanh(α r)/r)."""
    m = (m_near - m_far) * np.exp(-((r / sigma) ** 2)) + m_far
    if r > 1e-9:
        s = gain * np.tanh(sharpness * r) / r
    else:
        s = gain * sharpness
    return m, s
