"""The motion certificates verification runs: environment (with the clearance margin) and self collision.

Both prove the continuous polyline through a trajectory's waypoints, not a sample of it, by
conservative advancement (robot.collision.certify; docs/verification.md §2): spheres first, the
mesh hulls (pybullet) only for the segments the spheres could not certify.

- :func:`certified_env`: every link's hull keeps ``min(margin, d_0 / 2, d_T / 2)`` from the scene
  (``env_collision`` / ``low_clearance``), and the minimum clearance the index stores.
- :func:`certified_self`: no two link hulls the mesh checkers test come into contact
  (``self_collision``); a pair's distance shrinks at most by the downstream link's reach over the
  joints between the two (robot.collision.certify.relative_reach).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from experts import result as rc

__all__ = ["EnvCertificate", "certified_env", "certified_self", "lazy_ensemble"]


@dataclass(frozen=True)
class EnvCertificate:
    """What :func:`certified_env` found.

    Attributes:
        code: None (certified), ``env_collision`` or ``low_clearance``.
        min_clearance_m: the smallest mesh (hull) distance to the scene found at the configurations
            the certificate checked [m] (+inf without obstacles); negative = penetration.
        required_m: the clearance that was certified [m].
        mesh_checked: configurations that went to pybullet.
    """

    code: str | None
    min_clearance_m: float
    required_m: float
    mesh_checked: int


def lazy_ensemble(obstacles, finger_width: float | None = None) -> Callable[[], object]:
    """A function returning one CollisionEnsemble for `obstacles`, built on its first call."""
    holder: list = []

    def get():
        if not holder:
            from robot.collision.ensemble import CollisionEnsemble

            kw = {} if finger_width is None else {"finger_width": finger_width}
            holder.append(CollisionEnsemble(obstacles, **kw))
        return holder[0]

    return get


def _two_stage(traj, sfn, sreach, req_spheres, mfn, mreach, req_mesh, max_depth: int):
    """(certified, smallest mesh distance seen, mesh configurations checked) of the polyline `traj`:
    spheres (3 halvings, open segments kept), then the meshes on what is left."""
    from robot.collision.certify import certify_polyline

    if traj.shape[0] == 1:
        return True, np.inf, 0
    stage1 = certify_polyline(traj, sfn, sreach, req_spheres, max_depth=3, stop_on_violation=False)
    if stage1.certified:
        return True, np.inf, 0
    stage2, checked = _mesh_stage(stage1.open_a, stage1.open_b, mfn, mreach, req_mesh, max_depth)
    return stage2.certified, stage2.min_checked_m, checked


def _mesh_stage(open_a: np.ndarray, open_b: np.ndarray, mfn, mreach, required, max_depth: int):
    """(certify_segments of the open segments (U, 7) → (U, 7) by the mesh distances `mfn`,
    configurations sent to `mfn`). Each distinct end is measured once: the open segments of a
    polyline are mostly consecutive and share their ends, so this halves the pybullet queries (the
    same distances, so the same certificate)."""
    from robot.collision.certify import certify_segments

    n = open_a.shape[0]
    ends, inverse = np.unique(np.concatenate([open_a, open_b]), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    d = mfn(ends)
    cert = certify_segments(open_a, open_b, mfn, mreach, required, da=d[inverse[:n]], db=d[inverse[n:]],
                            max_depth=max_depth)
    return cert, ends.shape[0] + cert.num_checked


def _probe(traj, sfn, mfn, probe: int):
    """Mesh distances (P, L) at both ends and the `probe` waypoints of smallest sphere clearance."""
    smin = sfn(traj).min(axis=1)
    idx = np.unique(np.concatenate([[0, traj.shape[0] - 1], np.argsort(smin, kind="stable")[:probe]]))
    return mfn(traj[idx])


def certified_env(traj: np.ndarray, obstacles, *, margin_m: float, spheres=None, get_ensemble=None,
                  max_depth: int = 14, probe: int = 3) -> EnvCertificate:
    """Certify the polyline `traj` (T, 7) [rad] against the obstacles; see docs/verification.md §2.

    Required clearance, per link: ``min(margin_m, d_0 / 2, d_T / 2)`` with d_0, d_T the link's mesh
    clearance at the first and last configuration (ends that sit close to an obstacle, a target in a
    pocket, the base on its mount, stay admissible; half, so that the segment next to such an end can
    still be certified). ``required_m`` reports the smallest of them.

    Stage 1, spheres: segments certified by the sphere model (a lower bound of the mesh distance)
    need no mesh query. Stage 2, meshes: what is left is certified with pybullet's per-link hull
    distances, halving up to `max_depth` times. min_clearance_m: the mesh distance at every stage-2
    configuration and at the `probe` waypoints of smallest sphere clearance.
    """
    from robot.collision.certify import mesh_distance_fn, reach_table, sphere_distance_fn

    traj = np.atleast_2d(np.asarray(traj, dtype=np.float64))
    if len(obstacles) == 0:
        return EnvCertificate(None, float("inf"), margin_m, 0)
    if spheres is None:
        from robot.collision.spheres import SphereChecker

        spheres = SphereChecker(obstacles)
    get_ensemble = get_ensemble or lazy_ensemble(obstacles)
    sfn = sphere_distance_fn(spheres)
    pyb = get_ensemble().pybullet
    mfn, mreach = mesh_distance_fn(pyb)
    md = _probe(traj, sfn, mfn, probe)
    min_clear, checked = float(md.min()), md.shape[0]
    if min(md[0].min(), md[-1].min()) < 0:
        return EnvCertificate(rc.ENV_COLLISION, min_clear, margin_m, checked)
    # per link: the margin, capped at half the link's clearance at either end
    req_mesh = np.clip(np.minimum(margin_m, 0.5 * np.minimum(md[0], md[-1])), 0.0, None)
    req_link = np.full(len(reach_table().link), float(margin_m))
    req_link[pyb.collision_link_rows] = req_mesh
    required = float(req_mesh.min())
    sreach, links = reach_table().sphere, spheres.model.link

    def run(req_l: np.ndarray, req_m: np.ndarray):
        return _two_stage(traj, sfn, sreach, req_l[links], mfn, mreach, req_m, max_depth)

    ok = not np.any(md < req_mesh)
    if ok:
        ok, low, n = run(req_link, req_mesh)
        min_clear, checked = min(min_clear, low), checked + n
    if ok:
        return EnvCertificate(None, min_clear, required, checked)
    if min_clear >= 0 and required > 0:
        # stopped at a configuration below the margin: search on at margin 0 to tell a penetration
        _, low, n = run(np.zeros_like(req_link), np.zeros_like(req_mesh))
        min_clear, checked = min(min_clear, low), checked + n
    code = rc.ENV_COLLISION if min_clear < 0 else rc.LOW_CLEARANCE
    return EnvCertificate(code, min_clear, required, checked)


def certified_self(traj: np.ndarray, self_screen, get_ensemble: Callable[[], object], *,
                   max_depth: int = 14) -> str | None:
    """``self_collision`` unless the polyline `traj` (T, 7) [rad] is certified self-collision free.

    Stage 1: per link pair of `self_screen` (a SphereChecker testing the mesh checkers' pairs,
    experts.verify.self_screen_checker), the smallest sphere gap; stage 2, for the segments left
    open: pybullet's hull-hull distance of the pairs stage 1 left open on some of them (the others
    are proven apart along every open segment: the spheres contain the hulls; round 7: 2.3 of the
    44 pairs on average in cubbies, where all 44 were queried before). A pair's distance shrinks
    along a segment by at most Σ_{r_a < j ≤ r_b} |Δq_j| R_j (robot.collision.certify.relative_reach).
    A checked configuration with two hulls in contact, or a segment still open after `max_depth`
    halvings, gives ``self_collision``.
    """
    from robot.collision.certify import self_mesh_distance_fn, self_sphere_distance_fn

    traj = np.atleast_2d(np.asarray(traj, dtype=np.float64))
    sfn, sreach = self_sphere_distance_fn(self_screen)
    if traj.shape[0] == 1:
        open_pairs = sfn(traj)[0] < 0
        if not open_pairs.any():
            return None
        pyb = get_ensemble().pybullet
        mfn, _ = self_mesh_distance_fn(pyb, columns=_mesh_pair_columns(self_screen, pyb, open_pairs))
        return None if np.all(mfn(traj) >= 0) else rc.SELF_COLLISION
    from robot.collision.certify import certify_polyline

    stage1 = certify_polyline(traj, sfn, sreach, 0.0, max_depth=3, stop_on_violation=False)
    if stage1.certified:
        return None
    pyb = get_ensemble().pybullet
    columns = _mesh_pair_columns(self_screen, pyb, stage1.open_parts.any(axis=0))
    mfn, mreach = self_mesh_distance_fn(pyb, columns=columns)
    stage2, _ = _mesh_stage(stage1.open_a, stage1.open_b, mfn, mreach, 0.0, max_depth)
    return None if stage2.certified else rc.SELF_COLLISION


def _mesh_pair_columns(self_screen, pybullet_checker, open_groups: np.ndarray) -> np.ndarray:
    """Indices into the pybullet checker's ``self_pair_rows`` of the link pairs the sphere stage
    did not prove apart: those of `open_groups` (bool per pair group of `self_screen`), plus any
    pair the spheres do not test at all."""
    groups = self_screen.self_pair_groups[0]
    proven = {tuple(sorted(map(int, g))) for g, is_open in zip(groups, open_groups) if not is_open}
    rows = pybullet_checker.self_pair_rows
    return np.array([k for k, r in enumerate(rows) if tuple(sorted(map(int, r))) not in proven], dtype=np.int64)
