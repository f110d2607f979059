"""experts.ompl_spaces: a C++-made RealVectorStateSpace is the Python-made one minus the lookups."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ompl")

import experts.global_expert.ompl_joint as ompl_joint  # noqa: E402
from experts.global_expert.ompl_joint import JointPlanner  # noqa: E402
from experts.ompl_spaces import python_made_real_vector_space, real_vector_space  # noqa: E402
from robot.collision.spheres import SphereChecker  # noqa: E402
from robot.primitives import Cuboid, Obstacles  # noqa: E402
from robot.constants import REAL_JOINT_LIMITS  # noqa: E402


def test_dimension_bounds_and_distance_are_a_real_vector_space():
    from ompl import base as ob

    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    space = real_vector_space(7, lo, hi)
    assert space.getDimension() == 7
    b = space.getBounds()
    assert [b.low[i] for i in range(7)] == list(lo) and [b.high[i] for i in range(7)] == list(hi)
    rng = np.random.default_rng(3)
    a, c = rng.uniform(lo, hi), rng.uniform(lo, hi)
    sa, sc = ob.State(space), ob.State(space)
    for i in range(7):
        sa[i], sc[i] = float(a[i]), float(c[i])
    assert space.distance(sa(), sc()) == pytest.approx(np.linalg.norm(a - c), rel=1e-12)
    assert space.satisfiesBounds(sa())
    sa[6] = float(hi[6] + 0.1)
    assert not space.satisfiesBounds(sa())


@pytest.mark.parametrize("bad", [dict(dim=2), dict(dim=7, low=[0.0] * 7), dict(dim=7, low=[0.0] * 6, high=[1.0] * 6)])
def test_bad_arguments_say_what_is_wrong(bad):
    with pytest.raises(ValueError, match="real_vector_space"):
        real_vector_space(**bad)


def test_aitstar_plans_bit_for_bit_as_in_a_python_made_space(monkeypatch):
    """Same seed, same problem: the same path, iteration count and cost in both spaces (only the
    per-call override lookup differs), with a wall between the two ends so AIT* has to search."""
    wall = Obstacles.from_primitives([Cuboid(center=[0.45, 0.0, 0.5], dims=[0.05, 0.6, 0.4])])
    checker = SphereChecker(wall)

    def is_valid(q):
        return checker.free(q, REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1])

    start = np.array([-1.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.78])
    goal = np.array([1.0, 0.3, 0.0, -1.8, 0.0, 2.1, 0.78])
    assert is_valid(np.stack([start, goal])).all()
    kw = dict(seed=17, termination="iterations", max_iterations=3000, min_iterations=200, patience_iterations=300)

    def plan():
        return JointPlanner(is_valid).plan(start, goal[None], **kw)

    ours = [plan() for _ in range(2)]
    monkeypatch.setattr(ompl_joint, "real_vector_space", python_made_real_vector_space)
    theirs = plan()
    for r in ours:
        assert r.path is not None and theirs.path is not None
        assert r.iterations == theirs.iterations
        assert r.cost == theirs.cost
        np.testing.assert_array_equal(r.path, theirs.path)
    assert ours[0].path.shape[0] >= 3  # around the wall, not a straight line
