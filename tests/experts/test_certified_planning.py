"""The sphere form of the motion certificate in the Global planner's edges and the smoothing."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ompl")

from experts.global_expert.config import GlobalExpertConfig  # noqa: E402
from experts.global_expert.ompl_joint import JointPlanner  # noqa: E402
from experts.registry import get_expert  # noqa: E402
from experts.smoothing import smooth_path  # noqa: E402
from experts.verify import verify, within_limits  # noqa: E402
from robot.collision.certify import SphereCertifier  # noqa: E402
from robot.collision.fcl_checker import link_meshes  # noqa: E402
from robot.collision.spheres import SphereChecker  # noqa: E402
from robot.kinematics import LINK_NAMES, fk  # noqa: E402
from robot.primitives import Cuboid, Obstacles  # noqa: E402
from robot.transforms import matrix_to_quat  # noqa: E402

Q = np.array([0.0, 1.2, 0.0, -0.1, 0.0, 1.5, 0.0])


def _finger_wall() -> Obstacles:
    """A 4 mm × 4 mm × 4 mm block on the right finger's path when joint 1 turns (at Q)."""
    meshes = {n: v for n, v, _ in link_meshes()}
    t = fk(Q)[LINK_NAMES.index("panda_rightfinger")]
    p = t[:3, :3] @ meshes["panda_rightfinger"].mean(axis=0) + t[:3, 3]
    tangent = np.cross([0.0, 0.0, 1.0], p)
    tangent /= np.linalg.norm(tangent)
    radial = np.array([p[0], p[1], 0.0]) / np.hypot(p[0], p[1])
    rot = np.stack([tangent, radial, [0.0, 0.0, 1.0]], axis=1)
    return Obstacles.from_primitives([Cuboid(center=p, dims=[0.004, 0.004, 0.004], quat=matrix_to_quat(rot))])


def _validator(obstacles, certifier):
    checker = SphereChecker(obstacles)

    def is_valid(q):
        q = np.atleast_2d(q)
        ok = within_limits(q)
        ok[ok] = ~checker.in_collision(q[ok])
        return ok

    a, b = Q.copy(), Q.copy()
    a[0], b[0] = -0.3, 0.3
    planner = JointPlanner(is_valid, edge_certifier=certifier)
    si, space, keep = planner._space_information(np.stack([a, b]))
    return keep[1], planner._state(space, a), planner._state(space, b), (si, space, keep)


def test_certified_edge_rejects_a_wall_crossing_and_accepts_free_space():
    wall = _finger_wall()
    cert = SphereCertifier(SphereChecker(wall), 0.005)
    validator, s1, s2, _keep = _validator(wall, cert)
    assert not validator.checkMotion(s1(), s2())
    far = Obstacles.from_primitives([Cuboid(center=[0.0, 0.0, 2.5], dims=[0.1, 0.1, 0.1])])
    validator, s1, s2, _keep = _validator(far, SphereCertifier(SphereChecker(far), 0.005))
    assert validator.checkMotion(s1(), s2())


def test_smoothing_refuses_an_output_polyline_that_is_not_certified():
    wall = _finger_wall()
    path = np.stack([Q, Q])
    path[0, 0], path[1, 0] = -0.3, 0.3
    checker = SphereChecker(wall)
    out = smooth_path(path, is_valid=lambda q: ~checker.in_collision(q), certify=SphereCertifier(checker, 0.005))
    assert not out.valid
    assert smooth_path(path, is_valid=lambda q: np.ones(len(q), bool)).valid



def _wall_pair():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("tg", Path(__file__).with_name("test_global.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._wall_pair()


def test_global_expert_with_certified_edges_and_smoothing_is_verified():
    pair = _wall_pair()
    cfg = GlobalExpertConfig(planner_budget_s=0.5, time_limit_s=30.0, near_goals=0, certify_edges=True,
                             certify_smoothing=True)
    fwd, bwd = get_expert("global", cfg).solve_pair(pair, np.random.default_rng(0))
    for out, direction in ((fwd, "forward"), (bwd, "backward")):
        assert out.accepted, out.error_codes
        assert verify(out.trajectory, pair.problem(direction)) == ()
        assert out.metrics["min_clearance_m"] >= cfg.verify.clearance_margin_m - 1e-9
