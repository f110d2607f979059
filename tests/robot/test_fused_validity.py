"""The fused validity kernels behind SphereChecker.free / first_invalid: the same answers as the
limits test plus SphereChecker.in_collision, row by row, in cluttered scenes and at the limits."""

from __future__ import annotations

import numpy as np
import pytest

from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.primitives import Cuboid, Cylinder, Obstacles

LOW, HIGH = REAL_JOINT_LIMITS[:, 0] - 1e-6, REAL_JOINT_LIMITS[:, 1] + 1e-6


def _scene(rng) -> Obstacles:
    prims = [Cuboid([0.7, 0.0, -0.1], [0.8, 1.6, 0.04])]
    for _ in range(12):
        r, th = rng.uniform(0.25, 0.8), rng.uniform(-np.pi, np.pi)
        c = [r * np.cos(th), r * np.sin(th), rng.uniform(0.0, 0.9)]
        q = rng.normal(size=4)
        if rng.random() < 0.7:
            prims.append(Cuboid(c, rng.uniform(0.03, 0.3, 3), q / np.linalg.norm(q)))
        else:
            prims.append(Cylinder(c, rng.uniform(0.02, 0.15), rng.uniform(0.05, 0.4), q / np.linalg.norm(q)))
    return Obstacles.from_primitives(prims)


def _reference(checker: SphereChecker, q: np.ndarray) -> np.ndarray:
    ok = ((q >= LOW) & (q <= HIGH)).all(axis=1)
    ok[ok] = ~checker.in_collision(q[ok])
    return ok


@pytest.mark.parametrize("seed", [0, 1, 5])
def test_free_matches_limits_and_in_collision(seed):
    rng = np.random.default_rng(seed)
    checker = SphereChecker(_scene(rng))
    q = rng.uniform(REAL_JOINT_LIMITS[:, 0] - 0.05, REAL_JOINT_LIMITS[:, 1] + 0.05, (3000, 7))
    q[0] = NEUTRAL_CONFIG
    q[1, 3] = np.nan
    q[2] = REAL_JOINT_LIMITS[:, 1] + 1e-6  # on the inclusive bound
    want = _reference(checker, q)
    assert 0.2 < want.mean() < 0.9  # both answers occur (free, self, env and limit refusals)
    np.testing.assert_array_equal(checker.free(q, LOW, HIGH), want)
    assert not checker.free(q[1], LOW, HIGH)[0]
    assert checker.free(q[0], LOW, HIGH).shape == (1,)
    # one configuration at a time, as AIT*'s state callback asks
    np.testing.assert_array_equal([checker.free(row[None], LOW, HIGH)[0] for row in q[:200]], want[:200])


def test_free_with_mesh_fingers_matches_in_collision():
    rng = np.random.default_rng(3)
    checker = SphereChecker(_scene(rng), finger_width=0.035, mesh_fingers=True)
    q = rng.uniform(REAL_JOINT_LIMITS[:, 0] - 0.05, REAL_JOINT_LIMITS[:, 1] + 0.05, (300, 7))
    np.testing.assert_array_equal(checker.free(q, LOW, HIGH), _reference(checker, q))


@pytest.mark.parametrize("mesh_fingers", [False, True])
def test_first_invalid_on_edges(mesh_fingers):
    rng = np.random.default_rng(4)
    checker = SphereChecker(_scene(rng), finger_width=0.035 if mesh_fingers else 0.025, mesh_fingers=mesh_fingers)
    kinds = set()
    for _ in range(60 if mesh_fingers else 300):
        a, b = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], (2, 7))
        n = int(rng.integers(1, 80))
        q = a + np.linspace(0, 1, n)[:, None] * (b - a)
        ok = _reference(checker, q)
        first = checker.first_invalid(q, LOW, HIGH, in_order=True)
        assert first == (-1 if ok.all() else int(np.argmin(ok)))
        any_bad = checker.first_invalid(q, LOW, HIGH, in_order=False)
        assert (any_bad == -1) == ok.all()
        if any_bad >= 0:
            assert not ok[any_bad]
            kinds.add(any_bad == first)
    if not mesh_fingers:
        assert kinds == {True, False}  # coarse-to-fine finds other invalid rows than the first too
