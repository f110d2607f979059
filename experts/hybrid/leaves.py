"""Leaf terms of the geometric fabric, compiled with numba (one scalar or one 3-vector per call).

Each leaf i is a task map x_i = φ_i(q) with Jacobian J_i, a metric m_i (scalar or isotropic) and a
force f_i in `m_i ẍ + f_i = 0`; :mod:`experts.hybrid.fabric` pulls them back to joint space. The
functions here are the task-space parts only (docs/derivations.md gives the equations):

* :func:`box_distance` / :func:`cylinder_distance`: signed distance [m] from a point to a primitive and
  its unit gradient (the outward surface normal at the closest point), base frame; scalars in and
  out, the primitive read by index from the packed arrays (experts.hybrid.obstacles).
* :func:`barrier_leaf`: obstacle / joint-limit barrier on a distance x > 0: active only while
  approaching (ẋ < 0); metric m = λ w(x) / x with w(x) = (1 − x/x_c)² below the cut-off x_c, and the
  geometry ẍ = k ẋ² / x^p (pushes away, homogeneous of degree 2 in ẋ).
* :func:`attractor_leaf`: soft-normalised attractor ∇ψ = k tanh(α‖x‖) x/‖x‖ with the metric
  m(‖x‖) = (m_near − m_far) exp(−(‖x‖/σ)²) + m_far.

and the pulled-back leaves the rollout kernel (:func:`experts.hybrid.fabric._rollout`) calls once per
step, in this order: :func:`reset_pullback`, :func:`hand_attractors`, :func:`posture_leaf`,
:func:`obstacle_barriers`, :func:`self_barriers`, :func:`limit_barriers`. Each adds its terms to the
metric `mm` (7, 7) and the right-hand side `rhs` (7, 2) (column 0 the geometry Σ Jᵢᵀ (fᵢ + Mᵢ J̇ᵢ q̇),
column 1 the forcing) through the one accumulate step :func:`accumulate` (or
:func:`accumulate_diagonal` for J = ±e_j); gains come as :class:`experts.hybrid.fabric.FabricGains`
`g`. docs/derivations.md §8 maps them to the equations.

numba and reference counts (round 11, gdb counts of NRT incref/decref, ≈ 7 ns each): these made
numba update an array's reference count on every call in the per-pair loops, where straight-line
inlined helpers (:func:`accumulate`, :func:`clipped_rate`) did not: an inlined helper with
branches or early returns of its own, the two arms of one if/else each handing small scratch
arrays to an inlined helper, a function numba does not inline, a row view (``a[i]``). The point
and primitive helpers therefore take scalars and the packed arrays with an index, and return
scalars (CONTRIBUTING.md; docs/benchmarks.md, round 11).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from experts.hybrid.chain import point_jacobian_into
from robot.collision._kernels import box_sdf, cylinder_sdf

#: Distances below this are clamped when they divide [m].
MIN_DISTANCE = 1e-4


@njit(cache=True, inline="always")
def transform_point(t, k, local, i):  # pragma: no cover - compiled
    """T_k · local_i (x, y, z): point i of `local` (N, 3) in frame k of `t` (F, 4, 4) (or (F, 3, 4)),
    in the base frame.

    Scalars in and out, arrays read in place by index: in the fabric's per-sphere and per-pair loops
    numba kept an atomic reference-count update (NRT incref/decref, ≈ 7 ns each here) of every small
    scratch array handed to an inlined helper, and of every row view (``t[k]``), which cost more than
    the arithmetic (round 11: half of a rollout step's time).
    """
    x = t[k, 0, 0] * local[i, 0] + t[k, 0, 1] * local[i, 1] + t[k, 0, 2] * local[i, 2] + t[k, 0, 3]
    y = t[k, 1, 0] * local[i, 0] + t[k, 1, 1] * local[i, 1] + t[k, 1, 2] * local[i, 2] + t[k, 1, 3]
    z = t[k, 2, 0] * local[i, 0] + t[k, 2, 1] * local[i, 1] + t[k, 2, 2] * local[i, 2] + t[k, 2, 3]
    return x, y, z


@njit(cache=True, inline="always")
def _to_local(p0, p1, p2, center, rot, o):  # pragma: no cover - compiled
    """The point p in the frame of primitive o (centres (O, 3), `R_prim_in_base` (O, 3, 3)): R^T (p - c)."""
    d0 = p0 - center[o, 0]
    d1 = p1 - center[o, 1]
    d2 = p2 - center[o, 2]
    return (rot[o, 0, 0] * d0 + rot[o, 1, 0] * d1 + rot[o, 2, 0] * d2,
            rot[o, 0, 1] * d0 + rot[o, 1, 1] * d1 + rot[o, 2, 1] * d2,
            rot[o, 0, 2] * d0 + rot[o, 1, 2] * d1 + rot[o, 2, 2] * d2)


@njit(cache=True, inline="always")
def _to_base(rot, o, g0, g1, g2):  # pragma: no cover - compiled
    """R_o g: a direction from primitive o's frame back to the base frame."""
    return (rot[o, 0, 0] * g0 + rot[o, 0, 1] * g1 + rot[o, 0, 2] * g2,
            rot[o, 1, 0] * g0 + rot[o, 1, 1] * g1 + rot[o, 1, 2] * g2,
            rot[o, 2, 0] * g0 + rot[o, 2, 1] * g1 + rot[o, 2, 2] * g2)


@njit(cache=True, inline="always")
def box_distance(p0, p1, p2, center, rot, half, o):  # pragma: no cover - compiled
    """(signed distance [m] (< 0 inside), unit gradient gx, gy, gz (base frame)) of the point p to box
    o of the packed arrays (centres (O, 3), `R_box_in_base` (O, 3, 3), half sides (O, 3);
    :class:`experts.hybrid.obstacles.PackedObstacles`).

    The distance itself is the sphere checker's (robot.collision._kernels.box_sdf), so the fabric and
    the checkers agree to the bit. No allocation, no arrays but the packed ones (see
    :func:`transform_point`): this runs for every sphere-obstacle pair of every fabric step.
    """
    l0, l1, l2 = _to_local(p0, p1, p2, center, rot, o)
    d, g0, g1, g2 = box_sdf(l0, l1, l2, half[o, 0], half[o, 1], half[o, 2], True)
    gx, gy, gz = _to_base(rot, o, g0, g1, g2)
    return d, gx, gy, gz


@njit(cache=True, inline="always")
def cylinder_distance(p0, p1, p2, center, rot, radius, half_height, o):  # pragma: no cover - compiled
    """:func:`box_distance` for cylinder o of the packed arrays (centres (O, 3), rotations (O, 3, 3),
    radii (O,), half heights (O,); axis = local z, robot.collision._kernels.cylinder_sdf)."""
    l0, l1, l2 = _to_local(p0, p1, p2, center, rot, o)
    d, g0, g1, g2 = cylinder_sdf(l0, l1, l2, radius[o], half_height[o], True)
    gx, gy, gz = _to_base(rot, o, g0, g1, g2)
    return d, gx, gy, gz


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


# ---- pulled-back leaves: each adds J_iᵀ M_i J_i to M and its forces to rhs (7, 2) -----------


@njit(cache=True, inline="always")
def accumulate(mm, rhs, jac, r, m, scale, geometry, forcing):  # pragma: no cover - compiled
    """Pull back one scalar leaf with Jacobian row J = jac[r] (jac (R, 7)) and metric m.

    M += m Jᵀ J; rhs₀ += (Jᵀ scale) geometry; rhs₁ += Jᵀ forcing. The geometry term
    fᵢ + mᵢ J̇ᵢ q̇ is passed as `scale · geometry`: (1, fᵢ + mᵢ J̇ᵢ q̇) for the barriers and
    (mᵢ, J̇ᵢ q̇) for the attractors (fᵢ = 0), each in the evaluation order of that leaf.
    """
    for i in range(7):
        ji = jac[r, i]
        rhs[i, 0] += ji * scale * geometry
        rhs[i, 1] += ji * forcing
        for j in range(7):
            mm[i, j] += m * ji * jac[r, j]


@njit(cache=True, inline="always")
def accumulate_diagonal(mm, rhs, col, j, m, f):  # pragma: no cover - compiled
    """Pull back a leaf on joint j alone (J = ±e_j): M_jj += m, rhs[j, col] += f (f already signed)."""
    mm[j, j] += m
    rhs[j, col] += f


@njit(cache=True)
def reset_pullback(mm, rhs, base):  # pragma: no cover - compiled
    """M = base·I, rhs = 0."""
    for a in range(7):
        for b in range(7):
            mm[a, b] = base if a == b else 0.0
        rhs[a, 0] = 0.0
        rhs[a, 1] = 0.0


@njit(cache=True, inline="always")
def clipped_rate(jac, r, jac_prev, r_prev, qd, dt, clip):  # pragma: no cover - compiled
    """J̇ q̇ ≈ (jac[r] − jac_prev[r_prev]) q̇ / dt of one Jacobian row (rows (R, 7)), clipped to ±clip."""
    curv = 0.0
    for j in range(7):
        curv += (jac[r, j] - jac_prev[r_prev, j]) * qd[j]
    curv /= dt
    return min(clip, max(-clip, curv))


@njit(cache=True)
def hand_points_into(frames, eef, hand_offsets, hp, jh):  # pragma: no cover - compiled
    """The three hand points hp (3, 3) [m] of frame `eef` and their Jacobians jh (9, 7) (row 3k + axis)."""
    for k in range(3):
        hp[k, 0], hp[k, 1], hp[k, 2] = transform_point(frames, eef, hand_offsets, k)
        point_jacobian_into(frames, 7, hp[k], jh[3 * k : 3 * k + 3])


@njit(cache=True, inline="always")
def point_distance(p, target):  # pragma: no cover - compiled
    """‖p − target‖ of two 3-vectors [m]."""
    d = 0.0
    for a in range(3):
        e = p[a] - target[a]
        d += e * e
    return np.sqrt(d)


@njit(cache=True)
def hand_attractors(mm, rhs, hp, jh, jh_prev, target, qd, step, g):  # pragma: no cover - compiled
    """Attractor leaves of the three hand points hp (3, 3) toward target (3, 3) (docs/derivations.md (3), (4)).

    Point 0 has `attractor_gain`, the two orientation points `orientation_gain`; coordinate a of
    point k is row 3k + a of jh (9, 7); J̇q̇ from jh_prev (9, 7) (updated here; ignored at step 0).
    """
    for k in range(3):
        gain = g.attractor_gain if k == 0 else g.orientation_gain
        r = point_distance(hp[k], target[k])
        m, s = attractor_leaf(
            r, gain, g.attractor_sharpness, g.attractor_metric_far, g.attractor_metric_near, g.attractor_metric_radius
        )
        for a in range(3):
            curv = 0.0
            if step > 0:
                curv = clipped_rate(jh, 3 * k + a, jh_prev, 3 * k + a, qd, g.dt, g.curvature_clip)
            accumulate(mm, rhs, jh, 3 * k + a, m, m, curv, s * (hp[k, a] - target[k, a]))
        for a in range(3):
            for j in range(7):
                jh_prev[3 * k + a, j] = jh[3 * k + a, j]


@njit(cache=True)
def nullspace_posture(post_acc, q, posture, s, jh, lam):  # pragma: no cover - compiled
    """post_acc (7,) = N g, g = s (q − posture), N g = g − Jᵀ (J Jᵀ + λ² I)⁻¹ J g, J = jh (9, 7)."""
    jj = np.empty((9, 9))
    jg = np.empty(9)
    for u in range(9):
        acc = 0.0
        for j in range(7):
            acc += jh[u, j] * s * (q[j] - posture[j])
        jg[u] = acc
        for v in range(9):
            acc = 0.0
            for j in range(7):
                acc += jh[u, j] * jh[v, j]
            jj[u, v] = acc + (lam * lam if u == v else 0.0)
    y = np.linalg.solve(jj, jg)
    for j in range(7):
        acc = s * (q[j] - posture[j])
        for u in range(9):
            acc -= jh[u, j] * y[u]
        post_acc[j] = acc


@njit(cache=True)
def posture_leaf(mm, rhs, post_acc, q, posture, jh, g):  # pragma: no cover - compiled
    """Posture leaf x = q − posture, constant metric (docs/derivations.md §2, (4a)).

    With `posture_nullspace` the gradient is projected into the hand Jacobian's null space and
    written to post_acc (7,) as an acceleration; otherwise a plain attractor pulled back (J = I).
    """
    r2 = 0.0
    for j in range(7):
        e = q[j] - posture[j]
        r2 += e * e
    r = np.sqrt(r2)
    m, s = attractor_leaf(r, g.posture_gain, g.posture_sharpness, g.posture_metric, g.posture_metric, 1.0)
    if g.posture_nullspace:
        nullspace_posture(post_acc, q, posture, s, jh, g.posture_damping)
    else:
        for j in range(7):
            accumulate_diagonal(mm, rhs, 1, j, m, s * (q[j] - posture[j]))


@njit(cache=True, inline="always")
def proximity_damping_force(m, x, xd, g):  # pragma: no cover - compiled
    """Forcing of the proximity damping of a barrier leaf (metric m, distance x [m], rate xd)."""
    if x < g.proximity_radius:
        return m * g.proximity_damping * (1.0 - max(x, 0.0) / g.proximity_radius) * xd
    return 0.0


@njit(cache=True, inline="always")
def centre_distance(p0, p1, p2, centers, o):  # pragma: no cover - compiled
    """Distance [m] of the point p to centre o of `centers` (O, 3)."""
    d0 = p0 - centers[o, 0]
    d1 = p1 - centers[o, 1]
    d2 = p2 - centers[o, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True)
def obstacle_barriers(mm, rhs, frames, qd, sph, obs, jx_prev, have_prev, min_clear, g):  # pragma: no cover
    """Barriers of every robot sphere against every obstacle: (smallest clearance [m], collided).

    Pairs whose bounding-sphere distance or clearance minus the margin reaches `barrier_cutoff` are
    off (and forget their previous Jacobian, row si·O + oi of jx_prev (S·O, 7) / have_prev (S, O)).
    Collided: a sphere penetrates deeper than `collision_abort`. Obstacle oi is box oi, or cylinder
    oi − B. Per sphere, the pairs within the cut-off are listed first (boxes, then cylinders), then
    their leaves (docs/derivations.md (5)) are summed in that order.

    Written for numba's reference counting: the NamedTuples are unpacked once (reading a member
    inside the pair loop costs more than the pair's arithmetic), the boxes and the cylinders have a
    loop each, the distances take scalars and the packed arrays, and the barrier is written with
    straight-line helpers only. The box/cylinder choice inside one loop (scratch arrays handed to
    inlined distances in both arms) and a barrier helper with early returns made numba keep an
    atomic reference-count update (NRT incref/decref, ≈ 7 ns each here) of their array arguments
    on every pair: round 11 counted ≈ 13,000 per rollout step, a third of its time (module
    docstring; docs/benchmarks.md, round 11).
    """
    box_c, box_r, box_h, cyl_c, cyl_r, cyl_rad, cyl_hh = obs
    frame, joints, center, radius = sph
    n_box = box_c.shape[0]
    n_obs = n_box + cyl_c.shape[0]
    bound = np.empty(n_obs)  # bounding-sphere radius of each obstacle [m]
    for oi in range(n_box):
        bound[oi] = np.sqrt(box_h[oi, 0] ** 2 + box_h[oi, 1] ** 2 + box_h[oi, 2] ** 2)
    for ci in range(n_obs - n_box):
        bound[n_box + ci] = np.sqrt(cyl_rad[ci] ** 2 + cyl_hh[ci] ** 2)
    # the sphere's pairs within the cut-off: obstacle, clearance [m], unit normal (base frame)
    near, near_clear, near_n = np.empty(n_obs, dtype=np.int64), np.empty(n_obs), np.empty((n_obs, 3))
    ps, js, jx = np.empty(3), np.empty((3, 7)), np.empty((1, 7))
    collided = False
    for si in range(frame.shape[0]):
        p0, p1, p2 = transform_point(frames, frame[si], center, si)
        r = radius[si]
        k = 0
        for oi in range(n_box):
            if centre_distance(p0, p1, p2, box_c, oi) - bound[oi] - r - g.barrier_margin >= g.barrier_cutoff:
                have_prev[si, oi] = False
                continue
            dist, near_n[k, 0], near_n[k, 1], near_n[k, 2] = box_distance(p0, p1, p2, box_c, box_r, box_h, oi)
            near[k], near_clear[k] = oi, dist - r
            k += 1
        for ci in range(n_obs - n_box):
            if centre_distance(p0, p1, p2, cyl_c, ci) - bound[n_box + ci] - r - g.barrier_margin >= g.barrier_cutoff:
                have_prev[si, n_box + ci] = False
                continue
            dist, near_n[k, 0], near_n[k, 1], near_n[k, 2] = cylinder_distance(p0, p1, p2, cyl_c, cyl_r, cyl_rad,
                                                                              cyl_hh, ci)
            near[k], near_clear[k] = n_box + ci, dist - r
            k += 1
        jac_done = False
        for u in range(k):
            oi, clear = near[u], near_clear[u]
            min_clear = min(min_clear, clear)
            collided = collided or clear < -g.collision_abort
            x = clear - g.barrier_margin
            if x >= g.barrier_cutoff:
                have_prev[si, oi] = False
                continue
            if not jac_done:
                ps[0], ps[1], ps[2] = p0, p1, p2
                point_jacobian_into(frames, joints[si], ps, js)
                jac_done = True
            # J = n · js (row 0 of jx), ẋ = J q̇, J̇ q̇ from the previous step's J (clipped)
            pair = si * n_obs + oi
            xd = 0.0
            for j in range(7):
                jx[0, j] = near_n[u, 0] * js[0, j] + near_n[u, 1] * js[1, j] + near_n[u, 2] * js[2, j]
                xd += jx[0, j] * qd[j]
            curv = clipped_rate(jx, 0, jx_prev, pair, qd, g.dt, g.curvature_clip) if have_prev[si, oi] else 0.0
            for j in range(7):
                jx_prev[pair, j] = jx[0, j]
            have_prev[si, oi] = True
            m, fl = barrier_leaf(x, xd, g.barrier_gain, g.barrier_power, g.barrier_metric, g.barrier_cutoff)
            if m == 0.0:
                continue
            accumulate(mm, rhs, jx, 0, m, 1.0, fl + m * curv, proximity_damping_force(m, x, xd, g))
    return min_clear, collided


@njit(cache=True)
def self_barriers(mm, rhs, frames, qd, sph, self_a, self_b, cs, js_all, js_step, step, g):  # pragma: no cover
    """Self-collision barriers on sphere pairs (self_a, self_b) (P,) (docs/derivations.md §7).

    x = |c_a − c_b| − r_a − r_b − margin, J = nᵀ (J_a − J_b), J̇ ≈ 0. cs (S, 3) and js_all (S, 3, 7)
    are scratch; js_step (S,) marks the step each sphere's Jacobian was computed at.
    """
    center = sph.center
    radius = sph.radius
    joints = sph.joints
    for si in range(sph.frame.shape[0]):
        cs[si, 0], cs[si, 1], cs[si, 2] = transform_point(frames, sph.frame[si], center, si)
    jx = np.empty((1, 7))
    for pi in range(self_a.shape[0]):
        sa = self_a[pi]
        sb = self_b[pi]
        d0 = cs[sa, 0] - cs[sb, 0]
        d1 = cs[sa, 1] - cs[sb, 1]
        d2 = cs[sa, 2] - cs[sb, 2]
        dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        x = dist - radius[sa] - radius[sb] - g.self_barrier_margin
        if x >= g.self_barrier_cutoff or dist < 1e-9:
            continue
        for s2 in (sa, sb):
            if js_step[s2] != step:
                point_jacobian_into(frames, joints[s2], cs[s2], js_all[s2])
                js_step[s2] = step
        xd = 0.0
        for j in range(7):
            jx[0, j] = (
                d0 * (js_all[sa, 0, j] - js_all[sb, 0, j])
                + d1 * (js_all[sa, 1, j] - js_all[sb, 1, j])
                + d2 * (js_all[sa, 2, j] - js_all[sb, 2, j])
            ) / dist
            xd += jx[0, j] * qd[j]
        m, fl = barrier_leaf(
            x, xd, g.self_barrier_gain, g.barrier_power, g.self_barrier_metric, g.self_barrier_cutoff
        )
        if m == 0.0:
            continue
        accumulate(mm, rhs, jx, 0, m, 1.0, fl, proximity_damping_force(m, x, xd, g))


@njit(cache=True)
def limit_barriers(mm, rhs, q, qd, lo, hi, g):  # pragma: no cover - compiled
    """Joint-limit barriers on q − lo − margin (J = e_j) and hi − margin − q (J = −e_j) [rad]."""
    k, p, lam, cut = g.limit_gain, g.barrier_power, g.limit_metric, g.limit_cutoff
    for j in range(7):
        m, fl = barrier_leaf(q[j] - lo[j] - g.limit_margin, qd[j], k, p, lam, cut)
        accumulate_diagonal(mm, rhs, 0, j, m, fl)
        m, fl = barrier_leaf(hi[j] - g.limit_margin - q[j], -qd[j], k, p, lam, cut)
        accumulate_diagonal(mm, rhs, 0, j, m, -fl)
