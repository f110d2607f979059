"""The finger opening as a parameter: FK of the finger links, every checker, sphere conservativeness."""

from __future__ import annotations

import numpy as np
import pytest

from robot.collision.ensemble import CollisionEnsemble
from robot.collision.fcl_checker import FclChecker
from robot.collision.pybullet_checker import PybulletChecker
from robot.collision.spheres import SphereChecker, SphereModel
from robot.constants import FINGER_WIDTH, JOINT_LIMITS, NEUTRAL_CONFIG
from robot.kinematics import FINGER_WIDTH_RANGE, check_finger_width, fk, fk_torch, link_index
from robot.primitives import Cuboid, Cylinder, Obstacles
from robot.transforms import matrix_to_quat

WIDTHS = (0.0, 0.025, 0.04)
HAND = link_index("panda_hand")
LEFT, RIGHT = link_index("panda_leftfinger"), link_index("panda_rightfinger")


def test_fk_moves_only_the_finger_frames():
    q = np.random.default_rng(0).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (20, 7))
    base = fk(q)
    assert np.array_equal(base, fk(q, FINGER_WIDTH))  # the default is 0.025, bit for bit
    for w in WIDTHS:
        frames = fk(q, w)
        others = [i for i in range(frames.shape[1]) if i not in (LEFT, RIGHT)]
        assert np.array_equal(frames[:, others], base[:, others])
        hand_y = frames[:, HAND, :3, 1]
        # each finger sits w along ±y of the hand (its joint axes are +y and −y), same rotation
        np.testing.assert_allclose(frames[:, LEFT, :3, 3] - frames[:, RIGHT, :3, 3], 2 * w * hand_y, atol=1e-12)
        np.testing.assert_allclose(frames[:, LEFT, :3, :3], base[:, LEFT, :3, :3], atol=0)


def test_fk_torch_matches_numpy_at_every_width():
    torch = pytest.importorskip("torch")
    q = np.random.default_rng(1).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (5, 7))
    for w in WIDTHS:
        np.testing.assert_allclose(fk_torch(torch.as_tensor(q), w).numpy(), fk(q, w), atol=1e-12)


@pytest.mark.parametrize("bad", [-0.001, 0.0401, float("nan"), "wide", None])
def test_finger_width_out_of_range_is_rejected(bad):
    with pytest.raises(ValueError, match=r"finger_width must be"):
        check_finger_width(bad)
    with pytest.raises(ValueError, match=r"finger_width must be"):
        SphereChecker(Obstacles(), finger_width=bad)
    with pytest.raises(ValueError, match=r"finger_width must be"):
        FclChecker(Obstacles(), finger_width=bad)
    with pytest.raises(ValueError, match=r"finger_width must be"):
        PybulletChecker(Obstacles(), finger_width=bad)
    assert FINGER_WIDTH_RANGE == (0.0, 0.04)


def thin_plate_between_fingers(q: np.ndarray) -> Obstacles:
    """A 5.5 cm plate (2 × 5.5 × 2 cm, in the hand frame) centred between the finger pads."""
    t_hand = fk(q)[HAND]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.0, 0.09]) + t_hand[:3, 3]
    return Obstacles.from_primitives(
        [Cuboid(center=centre, dims=np.array([0.02, 0.055, 0.02]), quat=matrix_to_quat(t_hand[:3, :3]))]
    )


def test_grasp_between_open_fingers_every_checker():
    """Free at 0.04 (open), in collision at 0.025 (the paper's) and 0, in every checker."""
    q = np.asarray(NEUTRAL_CONFIG)
    obs = thin_plate_between_fingers(q)
    expected = {0.0: True, 0.025: True, 0.04: False}
    for w, hit in expected.items():
        got = {
            "spheres": bool(SphereChecker(obs, finger_width=w).env_collision(q)),
            "spheres (gripper)": bool(SphereChecker(obs, finger_width=w).gripper_collision(fk(q)[-1])),
            "pybullet": bool(PybulletChecker(obs, finger_width=w).env_collision(q)),
            "fcl": bool(FclChecker(obs, finger_width=w).env_collision(q)),
            "ensemble any": bool(CollisionEnsemble(obs, finger_width=w).env_collision(q, mode="any")),
            "ensemble all": bool(CollisionEnsemble(obs, finger_width=w).env_collision(q, mode="all")),
            "ensemble screened": bool(CollisionEnsemble(obs, screen=True, finger_width=w).env_collision(q)),
        }
        assert all(v == hit for v in got.values()), (w, got)
    # the default checker is the 0.025 one
    assert SphereChecker(obs).env_collision(q) and FclChecker(obs).env_collision(q)


def test_pybullet_checkers_of_different_widths_share_the_client():
    """Two checkers on the one pybullet client, interleaved, each answer at its own width."""
    q = np.asarray(NEUTRAL_CONFIG)
    obs = thin_plate_between_fingers(q)
    open_, paper = PybulletChecker(obs, finger_width=0.04), PybulletChecker(obs)
    for _ in range(3):
        assert not open_.env_collision(q)
        assert paper.env_collision(q)
        assert open_.min_distance(q) > 0 > paper.min_distance(q)


def cluttered_scene(rng: np.random.Generator) -> Obstacles:
    """A table plus 8-20 random boxes and cylinders around the robot (as tests/robot/test_collision.py)."""
    prims = [Cuboid([rng.uniform(0.6, 0.9), 0, rng.uniform(-0.3, 0.2)], [0.8, 1.6, 0.04])]
    for _ in range(rng.integers(8, 21)):
        r, th = rng.uniform(0.25, 0.85), rng.uniform(-np.pi, np.pi)
        c = [r * np.cos(th), r * np.sin(th), rng.uniform(0.0, 0.9)]
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        if rng.random() < 0.7:
            prims.append(Cuboid(c, rng.uniform(0.03, 0.3, 3), quat))
        else:
            prims.append(Cylinder(c, rng.uniform(0.02, 0.15), rng.uniform(0.05, 0.4), quat))
    return Obstacles.from_primitives(prims)


def near_finger_trials(rng: np.random.Generator, n: int, width: float):
    """n (configuration, one small obstacle within a few cm of a finger) pairs."""
    q = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))
    frames = fk(q, width)
    out = []
    for i in range(n):
        link = LEFT if rng.random() < 0.5 else RIGHT
        local = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.03, 0.03), rng.uniform(-0.01, 0.065)])
        centre = frames[i, link, :3, :3] @ local + frames[i, link, :3, 3]
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        if rng.random() < 0.6:
            prim = Cuboid(centre, rng.uniform(0.003, 0.04, 3), quat)
        else:
            prim = Cylinder(centre, rng.uniform(0.002, 0.02), rng.uniform(0.005, 0.06), quat)
        out.append((q[i], Obstacles.from_primitives([prim])))
    return out


@pytest.mark.parametrize("width", WIDTHS)
def test_sphere_model_conservative_near_the_fingers(width):
    """Obstacles placed at the fingers: wherever either mesh checker finds a collision, the spheres do."""
    rng = np.random.default_rng(int(width * 1e4) + 5)
    pb, fc = PybulletChecker(finger_width=width), FclChecker(finger_width=width)
    mesh_hits = missed = missed_refined = freed = 0
    for q, obs in near_finger_trials(rng, 400, width):
        pb.set_obstacles(obs)
        fc.set_obstacles(obs)
        mesh = bool(pb.env_collision(q)) or bool(fc.env_collision(q))
        sphere = bool(SphereChecker(obs, finger_width=width).env_collision(q))
        refined = bool(SphereChecker(obs, finger_width=width, mesh_fingers=True).env_collision(q))
        if mesh:
            mesh_hits += 1
            missed += not sphere
            missed_refined += not refined
        freed += sphere and not refined
    pb.close()
    print(f"\nwidth {width}: {mesh_hits} mesh collisions at the fingers, {missed} missed by the spheres, "
          f"{missed_refined} with mesh_fingers, which frees {freed} sphere hits")
    assert mesh_hits > 100  # the sample must hold many finger contacts, or the check means nothing
    assert missed == 0 and missed_refined == 0
    assert freed > 10  # the refinement is tighter than the spheres near the fingers


def test_mesh_fingers_decides_finger_only_contacts():
    """A 7 cm plate between open fingers: the finger spheres touch it, the meshes do not; with
    mesh_fingers the sphere checker answers as the meshes; a contact of another link stays a hit."""
    q = np.asarray(NEUTRAL_CONFIG)
    t_hand = fk(q)[HAND]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.0, 0.09]) + t_hand[:3, 3]
    plate = Cuboid(center=centre, dims=np.array([0.02, 0.07, 0.02]), quat=matrix_to_quat(t_hand[:3, :3]))
    obs = Obstacles.from_primitives([plate])
    assert SphereChecker(obs, finger_width=0.04).env_collision(q)
    assert not CollisionEnsemble(obs, finger_width=0.04).env_collision(q)
    refined = SphereChecker(obs, finger_width=0.04, mesh_fingers=True)
    assert not refined.env_collision(q) and not refined.in_collision(q)
    assert refined.min_distance(q) < 0  # distances stay the spheres' (conservative)
    # 0.4 mm from the pads: free for the meshes, but short of the 2 mm clearance, except near the
    # configurations the clearance tapers off at
    snug = Obstacles.from_primitives([Cuboid(center=centre, dims=np.array([0.02, 0.079, 0.02]),
                                             quat=matrix_to_quat(t_hand[:3, :3]))])
    assert not CollisionEnsemble(snug, finger_width=0.04).env_collision(q)
    tight = SphereChecker(snug, finger_width=0.04, mesh_fingers=True)
    assert tight.env_collision(q)
    tight.taper_clearance_near(q[None], radius_rad=0.1)
    assert not tight.env_collision(q) and not tight.in_collision(q)
    tight.taper_clearance_near(None)
    assert tight.env_collision(q)
    with pytest.raises(ValueError, match="taper configs"):
        tight.taper_clearance_near(np.zeros((1, 6)))
    wrist = Cuboid(center=fk(q)[link_index("panda_link7"), :3, 3], dims=[0.05, 0.05, 0.05])
    both = Obstacles.from_primitives([plate, wrist])
    assert SphereChecker(both, finger_width=0.04, mesh_fingers=True).env_collision(q)


@pytest.mark.parametrize("width", WIDTHS)
def test_sphere_model_conservative_in_clutter(width):
    """Random configurations in cluttered scenes at each opening: no mesh collision missed."""
    rng = np.random.default_rng(31 + int(width * 1e3))
    pb, hits = PybulletChecker(finger_width=width), 0
    for _ in range(6):
        obs = cluttered_scene(rng)
        q = rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (250, 7))
        pb.set_obstacles(obs)
        mesh = pb.env_collision(q) | FclChecker(obs, finger_width=width).env_collision(q)
        hits += int(mesh.sum())
        assert SphereChecker(obs, finger_width=width).env_collision(q[mesh]).all()
    pb.close()
    assert hits > 100


def test_sphere_centres_follow_the_fingers():
    model = SphereModel.load()
    q = np.random.default_rng(4).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (30, 7))
    for w in WIDTHS:
        np.testing.assert_allclose(model.sphere_centers(q, w), model.sphere_centers_from_frames(fk(q, w)), atol=1e-12)
    assert np.array_equal(model.sphere_centers(q), model.sphere_centers(q, FINGER_WIDTH))


def test_surface_points_follow_the_fingers():
    from robot.surface import RobotPointSampler
    from training.pointcloud import PointCloudSampler, gripper_pool

    q = np.random.default_rng(6).uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (4, 7))
    paper, open_ = RobotPointSampler(), RobotPointSampler(finger_width=0.04)
    assert np.array_equal(paper.all_points(q), RobotPointSampler(finger_width=FINGER_WIDTH).all_points(q))
    _, link = paper.link_points()
    moved = np.any(np.abs(open_.all_points(q) - paper.all_points(q)) > 1e-12, axis=(0, 2))
    assert set(np.flatnonzero(moved)) == set(np.flatnonzero(np.isin(link, [LEFT, RIGHT])))
    # the left finger's points move 15 mm along the hand's +y, the right finger's along −y
    hand_y = fk(q)[:, HAND, :3, 1]
    shift = open_.all_points(q) - paper.all_points(q)
    np.testing.assert_allclose(shift[:, link == LEFT], np.broadcast_to(0.015 * hand_y[:, None], shift[:, link == LEFT].shape), atol=1e-12)
    np.testing.assert_allclose(shift[:, link == RIGHT], np.broadcast_to(-0.015 * hand_y[:, None], shift[:, link == RIGHT].shape), atol=1e-12)
    # gripper (target) cloud in the right_gripper frame: wider with the fingers open
    frames0 = fk(np.zeros(7))
    axis = frames0[-1, :3, :3].T @ frames0[HAND, :3, 1]  # the fingers' axis in the right_gripper frame
    g_shift = open_.gripper_local_points() - paper.gripper_local_points()
    along = g_shift @ axis
    moved = np.abs(along) > 1e-9
    assert 0.05 < moved.mean() < 0.6  # the finger points (the hand's stay)
    np.testing.assert_allclose(np.abs(along[moved]), 0.015, atol=1e-12)  # each finger 15 mm outwards
    np.testing.assert_allclose(g_shift[moved], along[moved, None] * axis, atol=1e-12)
    assert {1.0, -1.0} == set(np.sign(along[moved]))
    # the loader's robot part: the same random draws give points that differ only on the fingers
    a = PointCloudSampler().robot(q, np.random.default_rng(0))
    b = PointCloudSampler(finger_width=0.04).robot(q, np.random.default_rng(0))
    assert a.shape == b.shape and not np.array_equal(a, b)
    assert np.mean(np.all(a == b, axis=2)) > 0.8  # the fingers carry a small share of the robot's points
    assert not np.array_equal(gripper_pool(finger_width=0.04), gripper_pool())
