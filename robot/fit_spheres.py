"""Fit the Panda's collision sphere model from the URDF collision meshes.

Regenerate the committed data with::

    python -m robot.fit_spheres            # writes robot/data/panda_spheres.json

What is covered: for every link with a collision mesh (pybullet_data's franka_panda/panda.urdf,
mesh origins applied), the *convex hull* of the mesh, which is the shape pybullet collides with
(it turns a dynamic body's .obj into its convex hull) and a superset of the mesh FCL uses. Every
point of a dense sample of the hull's surface *and* of its interior lies inside a sphere of that
link (+ `--margin`, which absorbs the gaps between sample points); so the union of a link's spheres
contains the link, and a sphere-free configuration is mesh-free.

How: candidate centres are points of each hull's medial axis (interior samples pushed inward until
their inscribed ball touches two faces) plus some plain interior samples. A candidate at depth d
(distance to the hull boundary) gets radius d + reach, so its sphere stays within the hull grown by
`reach`; a greedy set cover takes the candidate covering most uncovered sample points until all
are covered, then each sphere shrinks to the points only it covers. One reach, scaled per link by
REACH_SCALE, is bisected to the smallest value needing at most `--total` spheres. The two fingers
share a mesh but not its origin, so each is fitted in its own link frame. Deterministic under
`--seed`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["fit_model", "fit_link", "link_hulls", "sample_solid", "inner_depth", "medial_points", "main"]


def link_hulls() -> dict[str, "object"]:
    """Convex hull (trimesh.Trimesh, link frame) of every link's collision mesh, by link name."""
    import trimesh

    from robot import urdf

    out = {}
    for m in urdf.meshes("collision"):
        mesh = trimesh.load(m.filename, force="mesh")
        mesh.apply_transform(m.origin)
        out[m.link] = mesh.convex_hull
    return out


def sample_solid(hull, n_surface: int, n_volume: int, rng: np.random.Generator) -> np.ndarray:
    """Points on the surface and inside a convex hull (link frame), ((n_surface + n_volume), 3)."""
    import trimesh

    surf, _ = trimesh.sample.sample_surface(hull, n_surface, seed=int(rng.integers(2**31)))
    lo, hi = hull.bounds
    normals, offsets = hull.face_normals, np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0])
    vol = []
    while sum(len(v) for v in vol) < n_volume:
        cand = lo + rng.random((4 * n_volume, 3)) * (hi - lo)
        inside = np.all(cand @ normals.T - offsets <= 0, axis=1)
        vol.append(cand[inside])
    return np.concatenate([surf, np.concatenate(vol)[:n_volume]])


#: How far a link's spheres may reach beyond its hull, relative to the arm links: the fixed base
#: (link0) rarely meets obstacles, while the hand and fingers work in tight pockets and drawers.
REACH_SCALE = {"panda_link0": 2.0, "panda_link7": 0.8, "panda_hand": 0.5, "panda_leftfinger": 0.35,
               "panda_rightfinger": 0.35}


def hull_planes(hull) -> tuple[np.ndarray, np.ndarray]:
    """Outward face normals (F, 3) and offsets (F,) of a convex hull: inside ⇔ n·x − d ≤ 0 for all."""
    normals = hull.face_normals
    return normals, np.einsum("ij,ij->i", normals, hull.triangles[:, 0])


def inner_depth(hull, points: np.ndarray) -> np.ndarray:
    """Distance [m] from points inside a convex hull to its boundary (exact inside), (N,)."""
    normals, offsets = hull_planes(hull)
    return -np.max(points @ normals.T - offsets, axis=1)


def medial_points(hull, points: np.ndarray) -> np.ndarray:
    """Move interior points (N, 3) inward until their largest inscribed ball touches two faces.

    From x, the nearest face i (outward normal n_i) is left behind along −n_i; face j becomes
    equally near after t = (D_j − D_i) / (1 − n_i·n_j) (D = distances to the face planes). The
    result lies on the hull's medial axis, where candidate sphere centres are deepest.
    """
    normals, offsets = hull_planes(hull)
    dist = offsets[None] - points @ normals.T  # (N, F), >= 0 inside
    rows = np.arange(len(points))
    i = np.argmin(dist, axis=1)
    dot = normals[i] @ normals.T
    denom = 1.0 - dot
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (dist - dist[rows, i][:, None]) / denom
    t[(denom < 1e-9) | (t < 0)] = np.inf
    t[rows, i] = np.inf
    step = np.min(t, axis=1)
    step[~np.isfinite(step)] = 0.0
    return points - normals[i] * step[:, None]


def fit_link(points: np.ndarray, candidates: np.ndarray, depth: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy set cover of `points` (N, 3) by spheres reaching at most `reach` [m] beyond the hull.

    A candidate centre c (inside the hull, `depth` = its distance to the boundary) gets the radius
    depth + reach, so its sphere stays inside the hull grown by `reach`. The candidate covering the
    most uncovered points is taken until every point is covered.

    Returns:
        centres (k, 3), radii (k,) in the link frame.
    """
    radii = depth + reach
    d2 = np.sum((candidates[:, None, :] - points[None, :, :]) ** 2, axis=2)
    cover = d2 <= (radii[:, None] ** 2)
    uncovered = np.ones(len(points), dtype=bool)
    if not np.all(cover.any(axis=0)):
        return np.zeros((0, 3)), np.zeros(0)  # infeasible at this reach
    chosen = []
    while uncovered.any():
        gain = cover[:, uncovered].sum(axis=1)
        best = int(np.argmax(gain))
        chosen.append(best)
        uncovered &= ~cover[best]
    centres, radii = candidates[chosen], radii[chosen].copy()
    # shrink: each sphere only needs to reach the points no other sphere covers
    dist = np.sqrt(d2[chosen])
    for j in np.argsort(radii)[::-1]:
        others = np.delete(np.arange(len(radii)), j)
        covered_elsewhere = np.any(dist[others] <= radii[others, None], axis=0) if len(others) else np.zeros(len(points), bool)
        mine = ~covered_elsewhere
        radii[j] = dist[j, mine].max() if mine.any() else 0.0
    keep = radii > 0
    return centres[keep], radii[keep]


def _bisect_reach(fit_all, total: int, hi: float = 0.08, steps: int = 14):
    """The smallest shared reach [m] in [0, hi] (bisected `steps` times) whose fits need at most
    `total` spheres -> (reach, fits); `fit_all(reach)` returns (fits, sphere count).

    Raises:
        RuntimeError: no reach up to `hi` fits.
    """
    lo = 0.0
    best = None
    for _ in range(steps):
        mid = (lo + hi) / 2
        fits, count = fit_all(mid)
        print(f"  reach {mid * 1000:6.2f} mm -> {count} spheres", file=sys.stderr)
        if count <= total:
            hi, best = mid, (mid, fits)
        else:
            lo = mid
    if best is None:
        raise RuntimeError(f"Internal error: no fit with <= {total} spheres at reach {hi} m")
    return best


def _grow_to_cover(centres: np.ndarray, radii: np.ndarray, check: np.ndarray) -> int:
    """Grow `radii` (K,) in place until every point of `check` (P, 3) lies in a sphere: the point
    farthest outside grows its nearest sphere by its gap (+10 µm), repeatedly -> spheres grown."""
    grown = 0
    while True:
        gap = np.min(np.linalg.norm(check[:, None] - centres[None], axis=2) - radii[None], axis=1)
        if gap.max() <= 0:
            return grown
        i = int(np.argmax(gap))
        j = int(np.argmin(np.linalg.norm(check[i] - centres, axis=1) - radii))
        radii[j] += gap[i] + 1e-5
        grown += 1


def fit_model(total: int = 64, seed: int = 0, n_surface: int = 4000, n_volume: int = 1000,
              n_candidates: int = 1500, margin: float = 0.002, n_check: int = 40000) -> dict:
    """Fit the whole sphere model; returns the JSON-able dict written to robot/data.

    One reach (how far a sphere may stick out beyond its link's hull) is shared by all links and
    bisected to the smallest value whose set cover needs at most `total` spheres.
    """
    rng = np.random.default_rng(seed)
    hulls = link_hulls()
    shared: dict[str, str] = {}  # (the fingers share a mesh but not its origin: each is fitted)
    fit_links = [name for name in hulls if name not in shared]
    weight = {n: 1 + sum(1 for v in shared.values() if v == n) for n in fit_links}
    samples = {n: sample_solid(hulls[n], n_surface, n_volume, rng) for n in fit_links}
    cands = {}
    for n in fit_links:
        c = sample_solid(hulls[n], 0, n_candidates, rng)
        c = np.concatenate([medial_points(hulls[n], c), c[: n_candidates // 4]])  # medial + some interior
        cands[n] = (c, inner_depth(hulls[n], c))

    def fit_all(reach):
        fits = {n: fit_link(samples[n], *cands[n], reach * REACH_SCALE.get(n, 1.0)) for n in fit_links}
        if any(len(f[1]) == 0 for f in fits.values()):
            return None, 10**9
        return fits, sum(len(f[1]) * weight[n] for n, f in fits.items())

    reach, fits = _bisect_reach(fit_all, total)

    # margin, then a check on a fresh, denser sample: grow spheres until every point is inside
    spheres, report = [], {}
    for name in fit_links:
        centres, radii = fits[name]
        radii = radii + margin
        check = sample_solid(hulls[name], n_check, n_check // 4, rng)
        grown = _grow_to_cover(centres, radii, check)
        report[name] = {"spheres": len(radii), "reach_beyond_hull_m": round(reach * REACH_SCALE.get(name, 1.0) + margin, 5),
                        "grown_on_check": grown}
        for owner in [name] + [k for k, v in shared.items() if v == name]:
            for c, r in zip(centres, radii):
                spheres.append({"link": owner, "center": [round(float(x), 6) for x in c], "radius": round(float(r) + 1e-6, 6)})
    return {
        "description": "Panda collision spheres fitted by robot/fit_spheres.py; centres in each link frame [m]",
        "generator": "python -m robot.fit_spheres",
        "params": {"total": total, "seed": seed, "n_surface": n_surface, "n_volume": n_volume,
                   "n_candidates": n_candidates, "margin": margin, "n_check": n_check},
        "covers": "convex hull of each link's URDF collision mesh (surface and interior)",
        "report": report,
        "spheres": spheres,
    }


def main(argv: list[str] | None = None) -> int:
    from robot.constants import data_path

    p = argparse.ArgumentParser(prog="python -m robot.fit_spheres", description=__doc__.splitlines()[0])
    p.add_argument("--total", type=int, default=64, help="spheres in total (50-80)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--margin", type=float, default=0.002, help="radius added after fitting [m]")
    p.add_argument("--out", type=Path, default=None, help="output JSON (default robot/data/panda_spheres.json)")
    args = p.parse_args(argv)
    if not 1 <= args.total <= 200:
        p.error(f"--total must be in [1, 200], got {args.total}")
    model = fit_model(total=args.total, seed=args.seed, margin=args.margin)
    out = args.out or data_path("panda_spheres.json")
    out.write_text(json.dumps(model, indent=1) + "\n")
    print(f"wrote {len(model['spheres'])} spheres to {out}")
    for name, rep in model["report"].items():
        print(f"  {name:18s} {rep['spheres']:2d} spheres, reach beyond hull <= {rep['reach_beyond_hull_m'] * 1000:5.1f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
