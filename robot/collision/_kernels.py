"""numba kernels of the sphere checker: fused FK -> sphere centres, sphere vs box/cylinder SDF.

Everything is float64, `fastmath=False`, serial (`parallel=False`): one configuration per outer
iteration, so a Ray worker uses one core. Shapes:

- chain: parents (K,) int, kinds (K,) int (0 fixed, 1 revolute, 2 prismatic), origins (K, 4, 4),
  shifts (K, 3) (prismatic offset in the child frame), children (K,) int -- K steps of robot.kinematics.
- spheres: link (S,) int, local centres (S, 3), radii (S,), sorted by link; groups: start (G+1,) int
  (spheres of group g are start[g]:start[g+1]), group bound radius (G,) around the mean centre.
- primitives: kind (P,) int (0 box, 1 cylinder), centre (P, 3), R_prim_in_base (P, 3, 3),
  size (P, 3) = half extents (box) or (radius, half height, 0) (cylinder), bound radius (P,).
"""

from __future__ import annotations

import numpy as np
from numba import njit

KIND_FIXED, KIND_REVOLUTE, KIND_PRISMATIC = 0, 1, 2
PRIM_BOX, PRIM_CYLINDER = 0, 1


@njit(cache=True, fastmath=False)
def _centres_row(q, b, parents, children, kinds, origins, shifts, sph_link, sph_local, frames, tmp, out):
    """Sphere centres (S, 3) into `out` for row b of q (B, 7); frames (n_frames, 3, 4) and tmp (3, 4)
    are scratch. Frames are kept as their top 3×4 block (rotation | translation)."""
    for i in range(3):
        for j in range(4):
            frames[0, i, j] = 1.0 if i == j else 0.0
    ji = 0
    for k in range(parents.shape[0]):
        p = parents[k]
        c = children[k]
        # tmp = frames[p] @ origins[k] (origins' last row is 0 0 0 1)
        for i in range(3):
            f0 = frames[p, i, 0]
            f1 = frames[p, i, 1]
            f2 = frames[p, i, 2]
            for j in range(4):
                tmp[i, j] = f0 * origins[k, 0, j] + f1 * origins[k, 1, j] + f2 * origins[k, 2, j]
            tmp[i, 3] += frames[p, i, 3]
        if kinds[k] == KIND_REVOLUTE:
            cq = np.cos(q[b, ji])
            sq = np.sin(q[b, ji])
            ji += 1
            for i in range(3):
                x = tmp[i, 0]
                y = tmp[i, 1]
                frames[c, i, 0] = x * cq + y * sq
                frames[c, i, 1] = -x * sq + y * cq
                frames[c, i, 2] = tmp[i, 2]
                frames[c, i, 3] = tmp[i, 3]
        else:
            for i in range(3):
                for j in range(4):
                    frames[c, i, j] = tmp[i, j]
            if kinds[k] == KIND_PRISMATIC:
                for i in range(3):
                    frames[c, i, 3] += (
                        tmp[i, 0] * shifts[k, 0] + tmp[i, 1] * shifts[k, 1] + tmp[i, 2] * shifts[k, 2]
                    )
    for s in range(sph_link.shape[0]):
        l = sph_link[s]
        x = sph_local[s, 0]
        y = sph_local[s, 1]
        z = sph_local[s, 2]
        for i in range(3):
            out[s, i] = frames[l, i, 0] * x + frames[l, i, 1] * y + frames[l, i, 2] * z + frames[l, i, 3]


@njit(cache=True, fastmath=False)
def sphere_centres(q, n_frames, parents, children, kinds, origins, shifts, sph_link, sph_local):
    """Sphere centres in the base frame for configurations q (B, 7) -> (B, S, 3)."""
    b_n = q.shape[0]
    out = np.empty((b_n, sph_link.shape[0], 3))
    frames = np.zeros((n_frames, 3, 4))
    tmp = np.zeros((3, 4))
    for b in range(b_n):
        _centres_row(q, b, parents, children, kinds, origins, shifts, sph_link, sph_local, frames, tmp, out[b])
    return out


@njit(cache=True, fastmath=False)
def box_sdf(lx, ly, lz, hx, hy, hz, want_grad):
    """Signed distance [m] of a point (lx, ly, lz) in the box's frame to a box of half-sides (hx, hy, hz)
    (< 0 inside), and its unit gradient in that frame (zeros without `want_grad`): (d, gx, gy, gz).

    The one box distance of the code base: the sphere checker (:func:`_prim_sdf`) and the Hybrid
    fabric's barriers (experts.hybrid.leaves.box_distance) both call it. No allocation."""
    qx = abs(lx) - hx
    qy = abs(ly) - hy
    qz = abs(lz) - hz
    ox = max(qx, 0.0)
    oy = max(qy, 0.0)
    oz = max(qz, 0.0)
    outside = np.sqrt(ox * ox + oy * oy + oz * oz)
    inside = min(max(qx, max(qy, qz)), 0.0)
    d = outside + inside
    gx = 0.0
    gy = 0.0
    gz = 0.0
    if want_grad:
        if outside > 0.0:
            gx = ox / outside * (1.0 if lx >= 0 else -1.0)
            gy = oy / outside * (1.0 if ly >= 0 else -1.0)
            gz = oz / outside * (1.0 if lz >= 0 else -1.0)
        elif qx >= qy and qx >= qz:
            gx = 1.0 if lx >= 0 else -1.0
        elif qy >= qz:
            gy = 1.0 if ly >= 0 else -1.0
        else:
            gz = 1.0 if lz >= 0 else -1.0
    return d, gx, gy, gz


@njit(cache=True, fastmath=False)
def cylinder_sdf(lx, ly, lz, radius, half_height, want_grad):
    """Signed distance [m] of a point in the cylinder's frame (axis local z) to a cylinder of `radius`
    and `half_height` [m], and its unit gradient in that frame (zeros without `want_grad`):
    (d, gx, gy, gz). Shared like :func:`box_sdf`. No allocation."""
    rho = np.sqrt(lx * lx + ly * ly)
    dr = rho - radius
    dh = abs(lz) - half_height
    ox = max(dr, 0.0)
    oz = max(dh, 0.0)
    outside = np.sqrt(ox * ox + oz * oz)
    inside = min(max(dr, dh), 0.0)
    d = outside + inside
    gx = 0.0
    gy = 0.0
    gz = 0.0
    if want_grad:
        ux = 1.0
        uy = 0.0
        if rho > 1e-12:
            ux = lx / rho
            uy = ly / rho
        sz = 1.0 if lz >= 0 else -1.0
        if outside > 0.0:
            gr = ox / outside
            gx = gr * ux
            gy = gr * uy
            gz = oz / outside * sz
        elif dr >= dh:
            gx = ux
            gy = uy
        else:
            gz = sz
    return d, gx, gy, gz


@njit(cache=True, fastmath=False, inline="always")
def _prim_sdf(x, y, z, pk, pc, pr, ps, p, want_grad):
    """(d, gx, gy, gz): signed distance of point (x, y, z) to primitive p of the packed arrays (kinds
    (P,), centres (P, 3), rotations (P, 3, 3), sizes (P, 3)) and its gradient in the base frame
    (zeros without `want_grad`).

    Inlined, straight-line reads of the arrays by index, the gradient back as scalars: a row view
    (``pc[p]``), a scratch array, or an array argument of a function numba does not inline costs
    atomic reference-count updates (NRT incref/decref, ≈ 7 ns each here), more than this
    function's arithmetic (round 11). Only the scalar distance functions sit behind the branch.
    The arithmetic is experts.hybrid.leaves' `_to_local` / `_to_base`, written out: calling such
    array-taking inlined helpers from here (around the branch) brought the reference counts
    back (gdb: 209 instead of 93 per configuration of `free_rows`; capped distances 3x slower).
    """
    dx = x - pc[p, 0]
    dy = y - pc[p, 1]
    dz = z - pc[p, 2]
    r00, r01, r02 = pr[p, 0, 0], pr[p, 0, 1], pr[p, 0, 2]
    r10, r11, r12 = pr[p, 1, 0], pr[p, 1, 1], pr[p, 1, 2]
    r20, r21, r22 = pr[p, 2, 0], pr[p, 2, 1], pr[p, 2, 2]
    s0, s1, s2 = ps[p, 0], ps[p, 1], ps[p, 2]
    # local = R^T (p - c)
    lx = r00 * dx + r10 * dy + r20 * dz
    ly = r01 * dx + r11 * dy + r21 * dz
    lz = r02 * dx + r12 * dy + r22 * dz
    if pk[p] == PRIM_BOX:
        d, gx, gy, gz = box_sdf(lx, ly, lz, s0, s1, s2, want_grad)
    else:
        d, gx, gy, gz = cylinder_sdf(lx, ly, lz, s0, s1, want_grad)
    # back to the base frame: R g (zeros without want_grad)
    return (d, r00 * gx + r01 * gy + r02 * gz, r10 * gx + r11 * gy + r12 * gz, r20 * gx + r21 * gy + r22 * gz)


@njit(cache=True, fastmath=False)
def _group_centre(c, s0, s1):
    """Mean of the sphere centres s0..s1-1 of one configuration's centres c (S, 3): the centre of
    that group's bounding sphere."""
    mx = 0.0
    my = 0.0
    mz = 0.0
    for s in range(s0, s1):
        mx += c[s, 0]
        my += c[s, 1]
        mz += c[s, 2]
    inv = 1.0 / (s1 - s0)
    return mx * inv, my * inv, mz * inv

@njit(cache=True, fastmath=False)
def _env_row(c, radii, group_start, group_bound, pk, pc, pr, ps, pb):
    """True where a sphere of one configuration's centres c (S, 3) penetrates a primitive (sdf < radius);
    far link groups are culled by their bounding spheres."""
    for g in range(group_bound.shape[0]):
        s0 = group_start[g]
        s1 = group_start[g + 1]
        mx, my, mz = _group_centre(c, s0, s1)
        for p in range(pk.shape[0]):
            ddx = mx - pc[p, 0]
            ddy = my - pc[p, 1]
            ddz = mz - pc[p, 2]
            reach = group_bound[g] + pb[p]
            if ddx * ddx + ddy * ddy + ddz * ddz > reach * reach:
                continue
            # exact test of the group's bounding sphere (tight for large, flat primitives)
            if _prim_sdf(mx, my, mz, pk, pc, pr, ps, p, False)[0] >= group_bound[g]:
                continue
            for s in range(s0, s1):
                if _prim_sdf(c[s, 0], c[s, 1], c[s, 2], pk, pc, pr, ps, p, False)[0] < radii[s]:
                    return True
    return False


@njit(cache=True, fastmath=False)
def env_any(centres, radii, group_start, group_bound, pk, pc, pr, ps, pb):
    """True per row of centres (B, S, 3) where a sphere penetrates a primitive (sdf < radius)."""
    b_n = centres.shape[0]
    out = np.zeros(b_n, dtype=np.bool_)
    for b in range(b_n):
        out[b] = _env_row(centres[b], radii, group_start, group_bound, pk, pc, pr, ps, pb)
    return out


@njit(cache=True, fastmath=False)
def sphere_distance(centres, radii, pk, pc, pr, ps, pb, want_grad):
    """Per sphere: min over primitives of sdf(centre) − radius (B, S), and its gradient (B, S, 3).

    A primitive whose bounding sphere lies further than the best distance so far is skipped
    (|c − centre_p| − bound_p is a lower bound of its sdf). With no primitives the distance is
    +inf and the gradient zero.
    """
    b_n = centres.shape[0]
    s_n = centres.shape[1]
    p_n = pk.shape[0]
    dist = np.full((b_n, s_n), np.inf)
    grad = np.zeros((b_n, s_n, 3))
    for b in range(b_n):
        for s in range(s_n):
            x = centres[b, s, 0]
            y = centres[b, s, 1]
            z = centres[b, s, 2]
            best = np.inf
            for p in range(p_n):
                ex = x - pc[p, 0]
                ey = y - pc[p, 1]
                ez = z - pc[p, 2]
                lower = np.sqrt(ex * ex + ey * ey + ez * ez) - pb[p]
                if lower >= best:
                    continue
                d, gx, gy, gz = _prim_sdf(x, y, z, pk, pc, pr, ps, p, want_grad)
                if d < best:
                    best = d
                    if want_grad:
                        grad[b, s, 0] = gx
                        grad[b, s, 1] = gy
                        grad[b, s, 2] = gz
            dist[b, s] = best - radii[s]
    return dist, grad


@njit(cache=True, fastmath=False)
def min_distance(centres, radii, group_start, group_bound, pk, pc, pr, ps, pb):
    """min over spheres and primitives of sdf(centre) − radius, per row (B,); culls far groups."""
    b_n = centres.shape[0]
    g_n = group_bound.shape[0]
    p_n = pk.shape[0]
    out = np.full(b_n, np.inf)
    for b in range(b_n):
        best = np.inf
        for g in range(g_n):
            s0 = group_start[g]
            s1 = group_start[g + 1]
            mx, my, mz = _group_centre(centres[b], s0, s1)
            for p in range(p_n):
                ddx = mx - pc[p, 0]
                ddy = my - pc[p, 1]
                ddz = mz - pc[p, 2]
                lower = np.sqrt(ddx * ddx + ddy * ddy + ddz * ddz) - group_bound[g] - pb[p]
                if lower > best:
                    continue
                for s in range(s0, s1):
                    d = _prim_sdf(centres[b, s, 0], centres[b, s, 1], centres[b, s, 2], pk, pc, pr, ps, p, False)[0] - radii[s]
                    if d < best:
                        best = d
        out[b] = best
    return out


@njit(cache=True, fastmath=False)
def _pairs_row(c, radii, group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, gm):
    """True where a listed sphere pair of one configuration's centres c (S, 3) overlaps; gm (G, 3) scratch
    (the group means). See :func:`pairs_overlap`."""
    for g in range(group_bound.shape[0]):
        s0 = group_start[g]
        s1 = group_start[g + 1]
        for i in range(3):
            acc = 0.0
            for s in range(s0, s1):
                acc += c[s, i]
            gm[g, i] = acc / (s1 - s0)
    for k in range(gpair_a.shape[0]):
        ga = gpair_a[k]
        gb = gpair_b[k]
        dx = gm[ga, 0] - gm[gb, 0]
        dy = gm[ga, 1] - gm[gb, 1]
        dz = gm[ga, 2] - gm[gb, 2]
        rr = group_bound[ga] + group_bound[gb]
        if dx * dx + dy * dy + dz * dz >= rr * rr:
            continue
        for m in range(pair_start[k], pair_start[k + 1]):
            i = pair_a[m]
            j = pair_b[m]
            dx = c[i, 0] - c[j, 0]
            dy = c[i, 1] - c[j, 1]
            dz = c[i, 2] - c[j, 2]
            rr = radii[i] + radii[j]
            if dx * dx + dy * dy + dz * dz < rr * rr:
                return True
    return False


@njit(cache=True, fastmath=False)
def pairs_overlap(centres, radii, group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b):
    """True per row of centres (B, S, 3) where a listed sphere pair overlaps (distance < r_a + r_b).

    Sphere pairs are listed per group (link) pair k: pair_a/b[pair_start[k]:pair_start[k+1]] belong
    to groups gpair_a[k], gpair_b[k]; a group pair whose bounding spheres are apart is skipped.
    """
    b_n = centres.shape[0]
    out = np.zeros(b_n, dtype=np.bool_)
    gm = np.zeros((group_bound.shape[0], 3))
    for b in range(b_n):
        out[b] = _pairs_row(centres[b], radii, group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a,
                            pair_b, gm)
    return out


@njit(cache=True, fastmath=False)
def _row_free(q, b, lo, hi, parents, children, kinds, origins, shifts, sph_link, sph_local, radii, group_start,
              group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, pk, pc, pr, ps, pb, frames, tmp, c, gm):
    """Row b of q (B, 7): every joint within [lo, hi] (NaN is outside), no listed sphere pair
    overlapping (:func:`pairs_overlap`), no sphere penetrating a primitive (:func:`env_any`).
    frames, tmp, c (S, 3), gm (G, 3) are scratch."""
    for j in range(q.shape[1]):
        v = q[b, j]
        if not (v >= lo[j] and v <= hi[j]):
            return False
    _centres_row(q, b, parents, children, kinds, origins, shifts, sph_link, sph_local, frames, tmp, c)
    if _pairs_row(c, radii, group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, gm):
        return False
    return not _env_row(c, radii, group_start, group_bound, pk, pc, pr, ps, pb)


@njit(cache=True, fastmath=False)
def free_rows(q, lo, hi, n_frames, parents, children, kinds, origins, shifts, sph_link, sph_local, radii,
              group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, pk, pc, pr, ps, pb):
    """Fused single-pass validity of configurations q (B, 7) [rad] -> bool (B,) (:func:`_row_free`):
    the answers of the limits test and :func:`pairs_overlap` / :func:`env_any` on
    :func:`sphere_centres`, without the (B, S, 3) centres array."""
    b_n = q.shape[0]
    out = np.zeros(b_n, dtype=np.bool_)
    frames = np.zeros((n_frames, 3, 4))
    tmp = np.zeros((3, 4))
    c = np.empty((sph_link.shape[0], 3))
    gm = np.zeros((group_bound.shape[0], 3))
    for b in range(b_n):
        out[b] = _row_free(q, b, lo, hi, parents, children, kinds, origins, shifts, sph_link, sph_local, radii,
                           group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, pk, pc, pr, ps,
                           pb, frames, tmp, c, gm)
    return out


@njit(cache=True, fastmath=False)
def first_invalid(q, coarse_first, lo, hi, n_frames, parents, children, kinds, origins, shifts, sph_link,
                  sph_local, radii, group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, pk, pc,
                  pr, ps, pb):
    """Index of an invalid row of q (B, 7) by :func:`_row_free`, or -1 when every row is valid.

    In order (`coarse_first` False) it is the first invalid row. With `coarse_first` the rows are
    visited coarse to fine (every 2^k-th row for k descending: the edge's far end and middle first,
    where a collision in the middle of a straight edge shows soonest) and the first one found is
    returned, not necessarily the first in order; the -1 answer is the same either way."""
    b_n = q.shape[0]
    frames = np.zeros((n_frames, 3, 4))
    tmp = np.zeros((3, 4))
    c = np.empty((sph_link.shape[0], 3))
    gm = np.zeros((group_bound.shape[0], 3))
    step = 1
    if coarse_first:
        while step * 2 <= b_n:
            step *= 2
    while step >= 1:
        for b in range(step - 1, b_n, step):
            if step * 2 <= b_n and coarse_first and (b + 1) % (2 * step) == 0:
                continue  # visited at the coarser level
            if not _row_free(q, b, lo, hi, parents, children, kinds, origins, shifts, sph_link, sph_local, radii,
                             group_start, group_bound, gpair_a, gpair_b, pair_start, pair_a, pair_b, pk, pc, pr, ps,
                             pb, frames, tmp, c, gm):
                return b
        step //= 2
    return -1


@njit(cache=True, fastmath=False)
def sphere_distance_capped(centres, radii, group_start, group_bound, pk, pc, pr, ps, pb, cap):
    """Per sphere min(cap, min over primitives of sdf(centre) − radius), (B, S) [m].

    A lower bound where the true value exceeds `cap` is all the motion certificate needs, so whole
    link groups whose bounding sphere lies further than `cap` from a primitive's bounding sphere skip
    it (for a sphere s of group g: sdf(c_s) − r_s ≥ |m_g − c_p| − bound_p − bound_g), and so do single
    spheres whose centre is further than the best value so far.
    """
    b_n = centres.shape[0]
    s_n = centres.shape[1]
    g_n = group_bound.shape[0]
    p_n = pk.shape[0]
    out = np.empty((b_n, s_n))
    for b in range(b_n):
        for g in range(g_n):
            s0 = group_start[g]
            s1 = group_start[g + 1]
            for s in range(s0, s1):
                out[b, s] = cap
            mx, my, mz = _group_centre(centres[b], s0, s1)
            for p in range(p_n):
                ddx = mx - pc[p, 0]
                ddy = my - pc[p, 1]
                ddz = mz - pc[p, 2]
                if np.sqrt(ddx * ddx + ddy * ddy + ddz * ddz) - group_bound[g] - pb[p] >= cap:
                    continue
                for s in range(s0, s1):
                    x = centres[b, s, 0]
                    y = centres[b, s, 1]
                    z = centres[b, s, 2]
                    best = out[b, s] + radii[s]
                    ex = x - pc[p, 0]
                    ey = y - pc[p, 1]
                    ez = z - pc[p, 2]
                    if np.sqrt(ex * ex + ey * ey + ez * ez) - pb[p] >= best:
                        continue
                    d = _prim_sdf(x, y, z, pk, pc, pr, ps, p, False)[0]
                    if d < best:
                        out[b, s] = d - radii[s]
    return out
