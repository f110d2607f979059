"""The Global expert's planner rule (certify_retry): a thin wall its sampled edge checks step over."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ompl")

from experts import result as rc  # noqa: E402
from experts.global_expert.config import GlobalExpertConfig  # noqa: E402
from experts.global_expert.ompl_joint import segment_configs  # noqa: E402
from experts.registry import get_expert  # noqa: E402
from experts.verify import verify  # noqa: E402
from robot.collision.ensemble import CollisionEnsemble  # noqa: E402
from robot.collision.fcl_checker import link_meshes  # noqa: E402
from robot.collision.spheres import SphereChecker  # noqa: E402
from robot.kinematics import LINK_NAMES, eef_pose, fk  # noqa: E402
from robot.primitives import Cuboid, Obstacles  # noqa: E402
from scenes.problem import Candidate, PlanningProblem  # noqa: E402

Q = np.array([0.0, 1.2, 0.0, -0.1, 0.0, 1.5, 0.0])  # arm stretched: the fingertip 0.9 m from joint 1


def _tiny_cube(q1: float, size: float = 0.003) -> Obstacles:
    """A `size` cube 1 mm inside the right finger's outermost hull vertex with joint 1 at q1."""
    meshes = {n: v for n, v, _ in link_meshes()}
    q = Q.copy()
    q[0] = q1
    t = fk(q)[LINK_NAMES.index("panda_rightfinger")]
    pts = meshes["panda_rightfinger"] @ t[:3, :3].T + t[:3, 3]
    v = pts[np.argmax(np.hypot(pts[:, 0], pts[:, 1]))]
    d = (v - pts.mean(axis=0)) / np.linalg.norm(v - pts.mean(axis=0))
    return Obstacles.from_primitives([Cuboid(center=v - 0.001 * d, dims=[size] * 3)])


def _problem():
    a, b = Q.copy(), Q.copy()
    a[0], b[0] = -0.3, 0.3
    # the straight edge a -> b is checked at q1 = -0.3 + 0.05 k; the cube sits between two samples
    obstacles = _tiny_cube(0.025)
    return PlanningProblem(start_config=a, goal=Candidate(config=b, pose=eef_pose(b[None])[0]), obstacles=obstacles)


def test_sampled_checks_step_over_the_cube():
    problem = _problem()
    a, b = problem.start_config, problem.goal.config
    samples = np.vstack([a[None], segment_configs(a, b, np.radians(3.0))])
    assert not np.any(SphereChecker(problem.obstacles).in_collision(samples))
    mid = Q.copy()
    mid[0] = 0.025
    assert CollisionEnsemble(problem.obstacles).env_collision(mid[None], mode="any")[0]


def test_planner_rule_recovers_what_verification_rejects():
    problem = _problem()
    late = get_expert("global", GlobalExpertConfig(time_limit_s=60.0, near_goals=0, certify_retry=False))
    out = late.solve(problem, np.random.default_rng(0))
    assert rc.ENV_COLLISION in out.error_codes  # verification's certificate catches the crossing late
    expert = get_expert("global", GlobalExpertConfig(time_limit_s=60.0, near_goals=0))
    out = expert.solve(problem, np.random.default_rng(0))
    assert out.accepted, out.error_codes
    assert verify(out.trajectory, problem) == ()
    assert out.metrics["min_clearance_m"] >= expert.config.verify.clearance_margin_m
