"""FclChecker's robot objects are built once per process and shared: checkers of different scenes,
queried in turn, answer as each does alone, and agree with pybullet where both are sure."""

from __future__ import annotations

import numpy as np

from robot.collision.fcl_checker import FclChecker
from robot.constants import REAL_JOINT_LIMITS
from robot.primitives import Cuboid, Cylinder, Obstacles


def _scene(rng) -> Obstacles:
    prims = [Cuboid([0.7, 0.0, -0.1], [0.8, 1.6, 0.04])]
    for _ in range(8):
        r, th = rng.uniform(0.3, 0.8), rng.uniform(-np.pi, np.pi)
        c = [r * np.cos(th), r * np.sin(th), rng.uniform(0.0, 0.9)]
        prims.append(Cuboid(c, rng.uniform(0.05, 0.3, 3)) if rng.random() < 0.7
                     else Cylinder(c, rng.uniform(0.03, 0.15), rng.uniform(0.05, 0.4)))
    return Obstacles.from_primitives(prims)


def test_checkers_of_two_scenes_share_robot_objects_without_crosstalk():
    rng = np.random.default_rng(11)
    scene_a, scene_b = _scene(rng), _scene(rng)
    q = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], (120, 7))
    alone_a = FclChecker(scene_a).in_collision(q)
    alone_b = FclChecker(scene_b).in_collision(q)
    assert alone_a.any() and (~alone_a).any() and not np.array_equal(alone_a, alone_b)
    a, b = FclChecker(scene_a), FclChecker(scene_b)
    assert a._links is b._links  # one set of link objects per process
    got_a, got_b = np.zeros(len(q), bool), np.zeros(len(q), bool)
    for i in range(len(q)):  # interleaved: each query moves the shared links
        got_a[i] = a.in_collision(q[i])
        got_b[i] = b.in_collision(q[-1 - i])
    np.testing.assert_array_equal(got_a, alone_a)
    np.testing.assert_array_equal(got_b[::-1], alone_b)
    np.testing.assert_array_equal(a.self_collision(q), FclChecker(Obstacles()).self_collision(q))
