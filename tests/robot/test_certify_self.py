"""Self collision between checked configurations: the pair bound and the certificate (issue 10)."""

from __future__ import annotations

import numpy as np
import pytest

from experts import result as rc
from experts.certificate import certified_self
from experts.smoothing import interpolate_path
from experts.verify import VerifyConfig, collision_codes, self_screen_checker, verify
from robot.collision.certify import motion_bound, relative_reach, self_mesh_distance_fn, self_sphere_distance_fn
from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import LINK_NAMES, eef_pose
from robot.primitives import Obstacles
from scenes.problem import Candidate, PlanningProblem

# Found by a random search (free ends, 2.8° apart on every joint, so the old 3° sampling checks the
# two ends only): the left finger clips the base link near the middle of the segment.
QA = np.array([-0.09724334, 1.45428243, 0.38361313, -2.15838011, -0.02645683, 1.29744777, 1.2107766])
QB = np.array([-0.08738607, 1.50302263, 0.36258108, -2.12428098, -0.04776203, 1.34631699, 1.16892769])


@pytest.fixture(scope="module")
def ensemble():
    from robot.collision.ensemble import CollisionEnsemble

    return CollisionEnsemble(Obstacles())


def _problem(traj: np.ndarray) -> PlanningProblem:
    goal = Candidate(config=traj[-1], pose=eef_pose(traj[-1:])[0])
    return PlanningProblem(start_config=traj[0], goal=goal, obstacles=Obstacles())


def test_relative_reach_drops_the_shared_joints():
    reach = np.arange(1.0, 8.0)[None].repeat(3, axis=0)
    links = np.array([[LINK_NAMES.index("panda_link2"), LINK_NAMES.index("panda_link5")],
                      [LINK_NAMES.index("panda_link5"), LINK_NAMES.index("panda_link2")],
                      [LINK_NAMES.index("panda_link7"), LINK_NAMES.index("panda_rightfinger")]])
    out = relative_reach(links, reach * 10, reach)
    assert np.array_equal(out[0], [0, 0, 3, 4, 5, 6, 7])  # joints 3..5 move link5 relative to link2
    assert np.array_equal(out[1], [0, 0, 30, 40, 50, 60, 70])  # the downstream part is a here
    assert np.array_equal(out[2], np.zeros(7))  # both rigid on link7


def test_pair_distances_shrink_no_faster_than_the_bound(ensemble):
    rng = np.random.default_rng(3)
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    screen = self_screen_checker(Obstacles())
    for fn, reach in (self_mesh_distance_fn(ensemble.pybullet, max_distance=1.0), self_sphere_distance_fn(screen)):
        for _ in range(6):
            qa = rng.uniform(lo, hi)
            qb = np.clip(qa + rng.normal(size=7) * 0.3, lo, hi)
            s = np.linspace(0.0, 1.0, 21)
            d = fn(qa + s[:, None] * (qb - qa))
            m = motion_bound(qa[None], qb[None], reach)[0]
            # 1-Lipschitz in s with constant M, from either end (pybullet's GJK answers a rigid pair,
            # M = 0, to within a few µm)
            assert np.all(d >= d[0] - s[:, None] * m - 2e-5)
            assert np.all(d >= d[-1] - (1.0 - s)[:, None] * m - 2e-5)


def test_self_crossing_between_3deg_samples_is_caught(ensemble):
    traj = np.stack([QA, QB])
    assert np.abs(QB - QA).max() < np.radians(3.0)  # one 3° piece: the old check sees the ends only
    assert not np.any(ensemble.self_collision(traj))
    fine = QA + np.linspace(0.0, 1.0, 61)[:, None] * (QB - QA)
    assert np.any(ensemble.self_collision(fine))  # the crossing is real
    dense = interpolate_path(traj, np.radians(3.0))
    assert collision_codes(dense, Obstacles(), ensemble=ensemble, env=False) == ()  # the old rule misses it
    assert certified_self(traj, self_screen_checker(Obstacles()), lambda: ensemble) == rc.SELF_COLLISION
    problem = _problem(traj)
    assert rc.SELF_COLLISION in verify(traj, problem, ensemble=ensemble)
    assert rc.SELF_COLLISION not in verify(traj, problem, config=VerifyConfig(certify_self=False), ensemble=ensemble)


def _random_motion(rng: np.random.Generator, scale: float, steps: int) -> np.ndarray:
    """A straight joint motion (steps, 7) from a random in-limit start, each joint moved by
    N(0, scale) [rad] (clipped into the limits)."""
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    a = rng.uniform(lo, hi)
    b = np.clip(a + rng.normal(size=7) * scale, lo, hi)
    return a + np.linspace(0.0, 1.0, steps)[:, None] * (b - a)


def test_free_motions_are_certified_self_free(ensemble):
    screen = self_screen_checker(Obstacles())
    rng = np.random.default_rng(1)
    agree = 0
    for _ in range(6):
        traj = _random_motion(rng, 0.6, 50)
        sampled = bool(collision_codes(interpolate_path(traj, np.radians(0.5)), Obstacles(), ensemble=ensemble, env=False))
        certified = certified_self(traj, screen, lambda: ensemble) is not None
        assert certified or not sampled  # never free where a fine sampling finds a contact
        agree += certified == sampled
    assert agree == 6  # and, on these, no motion a fine sampling calls free is rejected


def test_self_pair_distances_of_some_pairs_equal_the_full_query(ensemble):
    """The mesh stage's restricted query (round 7): the same values as the full query's columns,
    asked first (computed) or after it (read from the full row)."""
    from robot.collision.pybullet_checker import PybulletChecker

    rng = np.random.default_rng(5)
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    q = rng.uniform(lo, hi, size=(12, 7))
    cols = np.array([7, 0, 31, 43])
    fresh = PybulletChecker(Obstacles())
    some = fresh.self_pair_distances(q, 0.2, columns=cols)
    full = fresh.self_pair_distances(q, 0.2)
    assert some.shape == (12, 4) and full.shape == (12, len(fresh.self_pair_rows))
    np.testing.assert_array_equal(some, full[:, cols])
    np.testing.assert_array_equal(fresh.self_pair_distances(q, 0.2, columns=cols[::-1]), full[:, cols[::-1]])
    assert fresh.self_pair_distances(q, 0.2, columns=np.zeros(0, dtype=int)).shape == (12, 0)


def test_open_parts_name_exactly_the_parts_a_segment_is_still_open_for():
    """certify_segments with stop_on_violation=False: per open segment, the parts whose certified
    clearance is below the requirement; the other parts' lower bound over it is ≥ the requirement."""
    from robot.collision.certify import certify_segments, segment_lower_bound

    reach = np.eye(3, 7)  # part k moves with joint k at 1 m/rad

    def fn(q):  # part 0 far, part 1 touching near q0 = 0.5, part 2 below zero at q1 > 0.9
        return np.stack([np.full(len(q), 5.0), np.abs(q[:, 0] - 0.5) - 1e-3, 1.0 - q[:, 1] - 0.1], axis=1)

    qa = np.zeros((3, 7))
    qb = np.zeros((3, 7))
    qb[0, 0] = 1.0  # crosses part 1's contact
    qb[1, 1] = 1.0  # ends where part 2 is below zero (held open)
    qb[2, 2] = 0.1  # free for every part
    cert = certify_segments(qa, qb, fn, reach, 0.0, max_depth=4, stop_on_violation=False)
    assert not cert.certified and cert.open_parts.shape == (cert.open_a.shape[0], 3)
    lb = segment_lower_bound(fn(cert.open_a), fn(cert.open_b), motion_bound(cert.open_a, cert.open_b, reach))
    np.testing.assert_array_equal(cert.open_parts, lb < 0)
    assert not cert.open_parts[:, 0].any() and cert.open_parts[:, 1].any() and cert.open_parts[:, 2].any()


def test_the_mesh_stage_asks_only_about_the_pairs_the_spheres_left_open(ensemble):
    """The finger-clips-the-base segment: stage 2 queries a few of the 44 pairs, finds the contact,
    and over random motions its verdict is the all-pairs stage's wherever that one certifies, and
    never free where a fine sampling finds a contact."""
    from experts.certificate import _mesh_stage
    from robot.collision.certify import certify_polyline

    asked = []
    pyb = ensemble.pybullet
    original = pyb.self_pair_distances

    def spy(q, max_distance=0.2, columns=None):
        asked.append(None if columns is None else len(columns))
        return original(q, max_distance, columns=columns)

    screen = self_screen_checker(Obstacles())
    pyb.self_pair_distances = spy
    try:
        assert certified_self(np.stack([QA, QB]), screen, lambda: ensemble) == rc.SELF_COLLISION
        assert asked and all(n is not None and 0 < n < len(pyb.self_pair_rows) for n in asked)
    finally:
        pyb.self_pair_distances = original
    sfn, sreach = self_sphere_distance_fn(screen)
    mfn, mreach = self_mesh_distance_fn(pyb)
    rng = np.random.default_rng(11)
    staged = 0
    for _ in range(10):
        traj = _random_motion(rng, 0.4, 30)
        stage1 = certify_polyline(traj, sfn, sreach, 0.0, max_depth=3, stop_on_violation=False)
        if stage1.certified:
            continue
        staged += 1
        every_pair = _mesh_stage(stage1.open_a, stage1.open_b, mfn, mreach, 0.0, 14)[0].certified
        free = certified_self(traj, screen, lambda: ensemble) is None
        assert free or not every_pair  # certified by all pairs -> certified by the open ones
        if free:
            assert not collision_codes(interpolate_path(traj, np.radians(0.5)), Obstacles(), ensemble=ensemble,
                                       env=False)
    assert staged >= 3
