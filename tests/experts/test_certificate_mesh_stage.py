"""The certificates' mesh stage measures each distinct segment end once: the same certificate as
certify_segments measuring every end, from about half the pybullet queries."""

from __future__ import annotations

import numpy as np

from experts.certificate import _mesh_stage
from robot.collision.certify import certify_segments, self_mesh_distance_fn
from robot.collision.pybullet_checker import PybulletChecker
from robot.constants import NEUTRAL_CONFIG
from robot.primitives import Obstacles


def test_mesh_stage_matches_certify_segments_with_fewer_queries():
    fn, reach = self_mesh_distance_fn(PybulletChecker(Obstacles()))
    rows = []

    def counted(q):
        rows.append(q.shape[0])
        return fn(q)

    rng = np.random.default_rng(2)
    for scale in (0.05, 0.4):  # a calm polyline and one that folds the arm onto itself
        path = NEUTRAL_CONFIG + np.cumsum(rng.normal(0.0, scale, (30, 7)), axis=0)
        qa, qb = path[:-1], path[1:]
        want = certify_segments(qa, qb, fn, reach, 0.0, max_depth=14)
        rows.clear()
        got, checked = _mesh_stage(qa, qb, counted, reach, 0.0, 14)
        assert got.certified == want.certified and got.violated == want.violated
        assert got.min_checked_m == want.min_checked_m and got.lower_bound_m == want.lower_bound_m
        np.testing.assert_array_equal(got.open_a, want.open_a)
        assert checked == sum(rows) == want.num_checked - (qa.shape[0] - 1)  # the 28 shared ends measured once
