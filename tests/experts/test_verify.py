"""verify() catches each error code on crafted trajectories, and passes a clean one."""

from __future__ import annotations

import numpy as np
import pytest

from experts import result as rc
from experts.smoothing import min_jerk
from experts.verify import VerifyConfig, points_in_cuboid, verify
from robot.constants import NEUTRAL_CONFIG, REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from robot.transforms import make_pose, rot_z
from scenes.problem import Candidate, PlanningProblem

pytest.importorskip("robot.collision.ensemble")

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
Q1 = Q0 + np.array([0.4, 0.2, 0.0, 0.2, 0.0, -0.2, 0.3])
TABLE = Cuboid(center=[0.6, 0.0, -0.03], dims=[0.8, 1.2, 0.04])


def _line(a, b, n=50):
    s, _, _ = min_jerk(np.linspace(0, 1, n))
    return a + s[:, None] * (b - a)


def _problem(goal_q, obstacles=(TABLE,), pose=None, volume=None, negatives=()):
    pose = eef_pose(goal_q[None])[0] if pose is None else pose
    goal = Candidate(config=goal_q, pose=pose, volume=volume, negative_volumes=negatives)
    return PlanningProblem(start_config=Q0, goal=goal, obstacles=Obstacles.from_primitives(list(obstacles)))


def test_clean_trajectory_passes():
    assert verify(_line(Q0, Q1), _problem(Q1)) == ()


def test_env_collision_at_waypoint_and_between_waypoints():
    traj = _line(Q0, Q1)
    mid = eef_pose(traj[25:26])[0, :3, 3]
    box = Cuboid(center=mid, dims=[0.05, 0.05, 0.05])
    assert rc.ENV_COLLISION in verify(traj, _problem(Q1, (TABLE, box)))
    # waypoints all free, the straight segment between two of them sweeps through a box
    a, b = Q0.copy(), Q0.copy()
    a[0], b[0] = -0.6, 0.6
    jump = np.concatenate([np.repeat(a[None], 25, 0), np.repeat(b[None], 25, 0)])
    hand = eef_pose(Q0[None])[0, :3, 3]
    wall = Cuboid(center=[hand[0], 0.0, hand[2]], dims=[0.1, 0.02, 0.1])
    problem = _problem(b, (TABLE, wall))
    from robot.collision.ensemble import CollisionEnsemble

    ens = CollisionEnsemble(problem.obstacles)
    assert not np.any(ens.env_collision(np.stack([a, b]), mode="any"))
    codes = verify(jump, problem, ensemble=ens)
    assert rc.ENV_COLLISION in codes and rc.HIGH_JERK in codes
    # screening by the (conservative) spheres changes nothing
    assert verify(jump, problem, config=VerifyConfig(screen_margin_m=None)) == codes


def test_self_collision():
    from robot.collision.ensemble import CollisionEnsemble

    rng = np.random.default_rng(3)
    ens = CollisionEnsemble(Obstacles())
    q = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], size=(400, 7))
    hit = np.asarray(ens.self_collision(q))
    assert hit.any()
    bad = q[np.argmax(hit)]
    traj = np.repeat(bad[None], 50, 0)
    assert rc.SELF_COLLISION in verify(traj, _problem(bad, obstacles=()))


def test_joint_limit():
    q = Q1.copy()
    q[5] = REAL_JOINT_LIMITS[5, 0] - 0.01  # inside the published limits, outside the real ones
    codes = verify(_line(Q0, q), _problem(q))
    assert rc.JOINT_LIMIT in codes
    q[5] = REAL_JOINT_LIMITS[5, 0] - 0.5e-5  # within the 1e-5 tolerance
    assert rc.JOINT_LIMIT not in verify(_line(Q0, q), _problem(q))


def test_a_trajectory_from_another_start_is_start_mismatch():
    """A free trajectory to the target that begins elsewhere passes every other check: only the
    start test rejects it (float32 rounding of a stored start is within the tolerance)."""
    other = Q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0])
    assert verify(_line(other, Q1), _problem(Q1)) == (rc.START_MISMATCH,)
    assert verify(_line(Q0.astype(np.float32).astype(np.float64), Q1), _problem(Q1)) == ()


def test_miss_position_and_orientation():
    traj = _line(Q0, Q1)
    target = eef_pose(Q1[None])[0]
    shifted = target.copy()
    shifted[:3, 3] += [0.015, 0.0, 0.0]
    assert verify(traj, _problem(Q1, pose=shifted)) == (rc.MISS_POSITION,)
    near = target.copy()
    near[:3, 3] += [0.009, 0.0, 0.0]
    assert verify(traj, _problem(Q1, pose=near)) == ()
    turned = make_pose(target[:3, :3] @ rot_z(np.radians(20)), target[:3, 3])
    assert verify(traj, _problem(Q1, pose=turned)) == (rc.MISS_ORIENTATION,)


def test_wrong_volume():
    traj = _line(Q0, Q1)
    hand = eef_pose(Q1[None])[0, :3, 3]
    around = Cuboid(center=hand, dims=[0.1, 0.1, 0.1])
    elsewhere = Cuboid(center=hand + [0.3, 0, 0], dims=[0.1, 0.1, 0.1])
    assert points_in_cuboid(hand, around)[0] and not points_in_cuboid(hand, elsewhere)[0]
    assert verify(traj, _problem(Q1, volume=around, negatives=(elsewhere,))) == ()
    assert verify(traj, _problem(Q1, volume=elsewhere)) == (rc.WRONG_VOLUME,)
    assert verify(traj, _problem(Q1, volume=around, negatives=(around,))) == (rc.WRONG_VOLUME,)


def test_high_jerk():
    traj = _line(Q0, Q1).copy()
    traj[30, 2] += 0.06  # third differences up to 3 × 0.06
    assert rc.HIGH_JERK in verify(traj, _problem(Q1))


def test_self_screen_never_misses_a_mesh_self_collision():
    """The sphere screen of the self check (mesh checkers' ignore list) flags every mesh self collision."""
    from experts.verify import self_screen_checker
    from robot.collision.ensemble import CollisionEnsemble
    from robot.constants import REAL_JOINT_LIMITS
    from robot.primitives import Cuboid, Obstacles

    obstacles = Obstacles.from_primitives([Cuboid(center=[2.0, 2.0, 2.0], dims=[0.1, 0.1, 0.1])])
    rng = np.random.default_rng(5)
    q = rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], size=(400, 7))
    mesh = np.asarray(CollisionEnsemble(obstacles).self_collision(q), dtype=bool)
    flagged = np.asarray(self_screen_checker(obstacles).self_collision(q), dtype=bool)
    assert mesh.sum() >= 10  # the sample has real self collisions
    assert not np.any(mesh & ~flagged)
    assert flagged.mean() < 0.9  # and the screen spares the meshes a real share of the configurations
