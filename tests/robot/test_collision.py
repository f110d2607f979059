"""Collision checkers: pybullet vs FCL agreement, sphere-model conservativeness, the ensemble."""

from __future__ import annotations

import numpy as np
import pytest

from robot.collision.ensemble import CollisionEnsemble
from robot.collision.fcl_checker import FclChecker
from robot.collision.pybullet_checker import PybulletChecker, shared_client
from robot.collision.spheres import SphereChecker, SphereModel
from robot.constants import JOINT_LIMITS, NEUTRAL_CONFIG
from robot.fit_spheres import link_hulls, sample_solid
from robot.kinematics import EEF_INDEX, LINK_NAMES, fk, point_jacobian
from robot.primitives import Cuboid, Cylinder, Obstacles

N_SCENES = 20
N_CONFIGS = 250  # per scene: 5,000 in all


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def cluttered_scene(rng) -> Obstacles:
    """A table under part of the workspace plus 8-20 boxes and cylinders around the robot."""
    prims = [Cuboid([rng.uniform(0.6, 0.9), 0, rng.uniform(-0.3, 0.2)], [0.8, 1.6, 0.04])]
    for _ in range(rng.integers(8, 21)):
        r, th = rng.uniform(0.25, 0.85), rng.uniform(-np.pi, np.pi)
        c = [r * np.cos(th), r * np.sin(th), rng.uniform(0.0, 0.9)]
        if rng.random() < 0.7:
            prims.append(Cuboid(c, rng.uniform(0.03, 0.3, 3), random_quat(rng)))
        else:
            prims.append(Cylinder(c, rng.uniform(0.02, 0.15), rng.uniform(0.05, 0.4), random_quat(rng)))
    return Obstacles.from_primitives(prims)


def random_configs(rng, n):
    return rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], (n, 7))


@pytest.fixture(scope="module")
def results():
    """Every checker's answers on N_SCENES × N_CONFIGS random (scene, configuration) pairs."""
    rng = np.random.default_rng(2024)
    pb = PybulletChecker()
    out = {k: [] for k in ("pb_env", "fcl_env", "sph_env", "pb_self", "fcl_self", "sph_self")}
    for _ in range(N_SCENES):
        obs = cluttered_scene(rng)
        q = random_configs(rng, N_CONFIGS)
        pb.set_obstacles(obs)
        fcl_checker = FclChecker(obs)
        spheres = SphereChecker(obs)
        out["pb_env"].append(pb.env_collision(q))
        out["fcl_env"].append(fcl_checker.env_collision(q))
        out["sph_env"].append(spheres.env_collision(q))
        out["pb_self"].append(pb.self_collision(q))
        out["fcl_self"].append(fcl_checker.self_collision(q))
        out["sph_self"].append(spheres.self_collision(q))
    pb.close()
    return {k: np.concatenate(v) for k, v in out.items()}


def test_mesh_checkers_agree(results):
    env = np.mean(results["pb_env"] == results["fcl_env"])
    self_ = np.mean(results["pb_self"] == results["fcl_self"])
    both = np.mean((results["pb_env"] | results["pb_self"]) == (results["fcl_env"] | results["fcl_self"]))
    print(f"\nmesh agreement on {len(results['pb_env'])} configs: env {env:.4%}, self {self_:.4%}, either {both:.4%}")
    # the sample must hold both outcomes, or agreement means nothing
    assert 0.05 < results["pb_env"].mean() < 0.95 and results["pb_self"].sum() > 50
    assert env >= 0.995 and self_ >= 0.995


def test_sphere_model_is_conservative(results):
    both = results["pb_env"] & results["fcl_env"]
    missed = both & ~results["sph_env"]
    free = ~(results["pb_env"] | results["fcl_env"])
    over = np.mean(results["sph_env"][free])
    print(f"\nsphere env: {both.sum()} mesh collisions, {missed.sum()} missed; flags {over:.2%} of mesh-free configs")
    assert missed.sum() == 0
    assert over < 0.25  # conservative, but not uselessly so


def test_sphere_self_collision_report(results):
    mesh = results["pb_self"] & results["fcl_self"]
    free = ~(results["pb_self"] | results["fcl_self"])
    fp = np.mean(results["sph_self"][free])
    fn = np.mean(~results["sph_self"][mesh]) if mesh.any() else 0.0
    print(f"\nsphere self: flags {fp:.2%} of mesh-free configs, misses {fn:.2%} of mesh self collisions")
    assert fp < 0.3 and fn < 0.5


def test_neutral_is_free_everywhere():
    obs = Obstacles()
    assert not PybulletChecker(obs).self_collision(NEUTRAL_CONFIG)
    assert not FclChecker(obs).self_collision(NEUTRAL_CONFIG)
    assert not SphereChecker(obs).self_collision(NEUTRAL_CONFIG)
    # and noisy neutral configurations (as the scenes' neutral candidates) are free of self collision
    rng = np.random.default_rng(0)
    q = NEUTRAL_CONFIG + rng.uniform(-0.25, 0.25, (200, 7))
    assert not SphereChecker(obs).self_collision(q).any()
    assert not FclChecker(obs).self_collision(q).any()


def test_sphere_fit_covers_dense_samples():
    model = SphereModel.load()
    assert 50 <= len(model) <= 80
    rng = np.random.default_rng(11)
    for name, hull in link_hulls().items():
        idx = model.indices([name])
        assert len(idx) > 0, name
        pts = sample_solid(hull, 20000, 5000, rng)
        gap = np.min(np.linalg.norm(pts[:, None] - model.centers_local[idx][None], axis=2) - model.radii[idx], axis=1)
        assert gap.max() <= 0, f"{name}: a sample point lies {gap.max() * 1000:.3f} mm outside every sphere"


def test_numba_sphere_centres_match_fk():
    model = SphereModel.load()
    q = random_configs(np.random.default_rng(3), 100)
    np.testing.assert_allclose(model.sphere_centers(q), model.sphere_centers_from_frames(fk(q)), atol=1e-12)


def test_sphere_distances_and_gradients():
    rng = np.random.default_rng(5)
    obs = cluttered_scene(rng)
    checker = SphereChecker(obs)
    q = random_configs(rng, 64)
    d, g = checker.sphere_distance_gradients(q)
    centres = checker.sphere_centers(q)
    np.testing.assert_allclose(d, obs.sdf(centres.reshape(-1, 3)).reshape(d.shape) - checker.radii, atol=1e-12)
    np.testing.assert_allclose(d.min(axis=1), checker.min_distance(q), atol=1e-12)
    np.testing.assert_array_equal(d.min(axis=1) < 0, checker.env_collision(q))
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), 1.0, atol=1e-9)
    eps = 1e-6
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        p = centres.reshape(-1, 3)
        fd = (obs.sdf(p + e) - obs.sdf(p - e)) / (2 * eps)
        close = np.abs(fd - g.reshape(-1, 3)[:, k]) < 1e-4
        assert close.mean() > 0.999  # (non-differentiable ridges aside)
    # chain rule through the point Jacobian: d distance / dq matches finite differences in q
    frames = fk(q[:1])
    model = checker.model
    s = int(np.argmin(d[0]))
    jac = point_jacobian(frames, int(model.link[s]), centres[:1, s : s + 1])[0, 0]  # (3, 7)
    dd_dq = g[0, s] @ jac
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = 1e-6
        fd = (checker.sphere_distances(q[:1] + dq)[0, s] - checker.sphere_distances(q[:1] - dq)[0, s]) / 2e-6
        assert abs(fd - dd_dq[j]) < 1e-5


def test_gripper_collision_matches_arm_spheres():
    rng = np.random.default_rng(8)
    obs = cluttered_scene(rng)
    checker = SphereChecker(obs)
    q = random_configs(rng, 500)
    poses = fk(q)[:, EEF_INDEX]
    grip = checker.model.indices(["panda_hand", "panda_leftfinger", "panda_rightfinger"])
    np.testing.assert_allclose(checker.gripper_sphere_centers(poses), checker.sphere_centers(q)[:, grip], atol=1e-12)
    d = checker.sphere_distances(q)[:, grip]
    np.testing.assert_array_equal(checker.gripper_collision(poses), (d < 0).any(axis=1))
    assert 0 < checker.gripper_collision(poses).mean() < 1
    assert checker.gripper_collision(poses[0]).shape == ()


def test_enclosing_box_and_far_obstacles():
    q = random_configs(np.random.default_rng(1), 20)
    inside = Obstacles.from_primitives([Cuboid([0, 0, 0.5], [3, 3, 3])])
    far = Obstacles.from_primitives([Cuboid([5, 5, 5], [0.5, 0.5, 0.5]), Cylinder([-5, 0, 0], 0.2, 0.5)])
    for checker in (SphereChecker(inside), PybulletChecker(inside), FclChecker(inside)):
        if isinstance(checker, FclChecker):
            continue  # FCL tests mesh surfaces against solids: a link wholly inside a box is covered below
        assert checker.env_collision(q).all(), type(checker).__name__
    for checker in (SphereChecker(far), PybulletChecker(far), FclChecker(far), SphereChecker(Obstacles())):
        assert not checker.env_collision(q).any(), type(checker).__name__
    assert np.all(np.isinf(SphereChecker(Obstacles()).min_distance(q)))
    # a thin wall through the arm: every checker sees it
    wall = Obstacles.from_primitives([Cuboid([0.0, 0.0, 0.55], [1.0, 1.0, 0.02])])
    up = np.zeros(7)
    up[3] = -0.1
    for checker in (SphereChecker(wall), PybulletChecker(wall), FclChecker(wall)):
        assert checker.env_collision(up), type(checker).__name__


def test_pybullet_reuses_one_client():
    client = shared_client()
    import pybullet as p

    checker = PybulletChecker()
    rng = np.random.default_rng(4)
    before = p.getNumBodies(physicsClientId=client.client)
    for _ in range(5):
        checker.set_obstacles(cluttered_scene(rng))
    assert shared_client() is client and checker.client == client.client
    assert p.getNumBodies(physicsClientId=client.client) <= before + 2  # (compounds of <= 16 shapes)
    checker.close()
    assert p.getNumBodies(physicsClientId=client.client) == before


def test_ensemble_modes_and_screening():
    rng = np.random.default_rng(9)
    obs = cluttered_scene(rng)
    q = random_configs(rng, 300)
    ens = CollisionEnsemble(obs)
    screened = CollisionEnsemble(obs, screen=True)
    any_ = ens.env_collision(q, mode="any")
    all_ = ens.env_collision(q, mode="all")
    assert np.all(all_ <= any_) and any_.any()
    np.testing.assert_array_equal(screened.env_collision(q, "any"), any_)
    np.testing.assert_array_equal(screened.env_collision(q, "all"), all_)
    expected = any_ | ens.self_collision(q, mode="any")
    np.testing.assert_array_equal(ens.in_collision(q), expected)
    assert isinstance(ens.in_collision(q[0]), (bool, np.bool_))
    with pytest.raises(ValueError, match="mode must be one of any, all"):
        ens.env_collision(q, mode="most")
    ens.close()
    screened.close()


@pytest.mark.parametrize(
    "bad, match",
    [(np.zeros((3, 6)), r"shape \(7,\) or \(B, 7\)"), (np.full(7, np.nan), "NaN")],
)
def test_bad_configurations(bad, match):
    obs = Obstacles.from_primitives([Cuboid([0.5, 0, 0.2], [0.1, 0.1, 0.1])])
    for checker in (SphereChecker(obs), PybulletChecker(obs), FclChecker(obs)):
        for method in ("env_collision", "self_collision"):
            with pytest.raises(ValueError, match=match):
                getattr(checker, method)(bad)
    with pytest.raises(ValueError, match="gripper poses"):
        SphereChecker(obs).gripper_collision(np.eye(3))
    with pytest.raises(TypeError, match="Obstacles"):
        SphereChecker([Cuboid([0, 0, 0], [1, 1, 1])])


def test_link_names_cover_every_collision_mesh():
    names = set(SphereModel.load().link_names)
    assert names == set(link_hulls())
    assert names <= set(LINK_NAMES)


def test_sphere_model_is_conservative_at_shallow_contacts():
    """The risky cases for a conservative model are shallow mesh penetrations: 40 scenes × 800
    configurations, keep those where the meshes penetrate by < 5 mm; the spheres must flag all."""
    rng = np.random.default_rng(77)
    pb = PybulletChecker()
    shallow = 0
    for _ in range(40):
        obs = cluttered_scene(rng)
        q = random_configs(rng, 800)
        pb.set_obstacles(obs)
        d = pb.min_distance(q, max_distance=0.01)
        near = (d < 0) & (d > -0.005)
        if not near.any():
            continue
        qn = q[near]
        both = pb.env_collision(qn) & FclChecker(obs).env_collision(qn)
        shallow += int(both.sum())
        assert SphereChecker(obs).env_collision(qn[both]).all()
    pb.close()
    print(f"\n{shallow} shallow (< 5 mm) mesh penetrations, all flagged by the spheres")
    assert shallow > 100
