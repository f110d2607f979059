"""Primitives: exact SDFs (against trimesh), surface sampling, the contract arrays and validation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from robot.primitives import Cuboid, Cylinder, Obstacles


def random_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_cuboid_sdf_matches_trimesh(rng):
    for _ in range(5):
        box = Cuboid(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.05, 0.4, 3), random_quat(rng))
        pts = box.center + rng.uniform(-0.4, 0.4, (400, 3))
        ours = box.sdf(pts)
        ref = -trimesh.proximity.signed_distance(box.mesh(), pts)  # trimesh: positive inside
        np.testing.assert_allclose(ours, ref, atol=1e-7)
        assert (ours < 0).any() and (ours > 0).any()


def test_cylinder_sdf_matches_trimesh(rng):
    sections = 256
    for _ in range(4):
        cyl = Cylinder(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.03, 0.2), rng.uniform(0.05, 0.4), random_quat(rng))
        pts = cyl.center + rng.uniform(-0.35, 0.35, (400, 3))
        ours = cyl.sdf(pts)
        ref = -trimesh.proximity.signed_distance(cyl.mesh(sections=sections), pts)
        # the mesh is an inscribed polygon: it lies inside the true cylinder by at most r (1 - cos(pi / n))
        tol = cyl.radius * (1 - np.cos(np.pi / sections)) + 1e-7
        np.testing.assert_allclose(ours, ref, atol=tol)


def test_sdf_is_one_lipschitz_and_zero_on_surface(rng):
    prims = [
        Cuboid([0.3, 0.1, 0.2], [0.2, 0.1, 0.3], random_quat(rng)),
        Cylinder([-0.2, 0.0, 0.1], 0.07, 0.25, random_quat(rng)),
    ]
    for prim in prims:
        surf = prim.sample_surface(2000, rng)
        assert surf.shape == (2000, 3)
        np.testing.assert_allclose(prim.sdf(surf), 0.0, atol=1e-12)
        a = rng.uniform(-0.5, 0.5, (500, 3))
        b = a + rng.normal(scale=0.05, size=a.shape)
        assert np.all(np.abs(prim.sdf(a) - prim.sdf(b)) <= np.linalg.norm(a - b, axis=1) + 1e-12)


def test_surface_samples_are_uniform_by_area(rng):
    box = Cuboid([0, 0, 0], [0.4, 0.2, 0.1])
    pts = box.sample_surface(40000, rng)
    big_faces = np.isclose(np.abs(pts[:, 2]), 0.05)  # the two 0.4 x 0.2 faces
    share = 2 * 0.4 * 0.2 / box.surface_area
    assert abs(big_faces.mean() - share) < 0.01
    cyl = Cylinder([0, 0, 0], 0.1, 0.3)
    pts = cyl.sample_surface(40000, rng)
    caps = np.isclose(np.abs(pts[:, 2]), 0.15)
    assert abs(caps.mean() - 2 * np.pi * 0.01 / cyl.surface_area) < 0.01


def make_obstacles(rng, n_box=5, n_cyl=3):
    prims = [Cuboid(rng.uniform(-1, 1, 3), rng.uniform(0.05, 0.3, 3), random_quat(rng)) for _ in range(n_box)]
    prims += [Cylinder(rng.uniform(-1, 1, 3), rng.uniform(0.03, 0.15), rng.uniform(0.05, 0.35), random_quat(rng)) for _ in range(n_cyl)]
    return Obstacles.from_primitives(prims), prims


def test_obstacles_sdf_is_min_over_primitives(rng):
    obs, prims = make_obstacles(rng)
    pts = rng.uniform(-1.2, 1.2, (300, 3))
    ref = np.min([p.sdf(pts) for p in prims], axis=0)
    np.testing.assert_allclose(obs.sdf(pts), ref, atol=1e-12)
    assert len(obs) == 8 and obs.num_cuboids == 5 and obs.num_cylinders == 3
    assert obs.primitives() == prims
    assert np.all(np.isinf(Obstacles().sdf(pts)))


def test_obstacles_sample_surface_by_area(rng):
    obs, prims = make_obstacles(rng)
    pts = obs.sample_surface(20000, rng)
    assert pts.shape == (20000, 3)
    np.testing.assert_allclose(obs.sdf(pts), 0.0, atol=1e-9)
    d = np.stack([p.sdf(pts) for p in prims], axis=1)
    owner = np.argmin(np.abs(d), axis=1)
    share = np.bincount(owner, minlength=len(prims)) / len(pts)
    areas = obs.surface_areas()
    np.testing.assert_allclose(share, areas / areas.sum(), atol=0.02)


def test_padded_round_trip(rng):
    obs, _ = make_obstacles(rng)
    arrays = obs.padded(12, 6)
    assert arrays["cuboid_dims"].shape == (12, 3) and arrays["cylinder_quats"].shape == (6, 4)
    assert np.all(arrays["cuboid_dims"][5:] == 0) and np.all(arrays["cylinder_radii"][3:] == 0)
    np.testing.assert_array_equal(arrays["cuboid_quats"][5:], [[1, 0, 0, 0]] * 7)
    back = Obstacles.from_arrays(**{k: v.astype(np.float32).astype(np.float64) for k, v in arrays.items()})
    assert len(back) == len(obs)
    np.testing.assert_allclose(back.cuboid_centers, obs.cuboid_centers, atol=1e-6)
    assert Obstacles.from_arrays(**obs.padded(5, 3)) == obs
    with pytest.raises(ValueError, match="cannot pad"):
        obs.padded(2, 6)


def test_mesh_of_all_primitives(rng):
    obs, prims = make_obstacles(rng, 2, 1)
    mesh = obs.mesh()
    assert len(mesh.faces) == sum(len(p.mesh().faces) for p in prims)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Cuboid([0, 0, 0], [0.1, -0.2, 0.1]), "dims"),
        (lambda: Cuboid([0, np.nan, 0], [0.1, 0.2, 0.1]), "center"),
        (lambda: Cuboid([0, 0], [0.1, 0.2, 0.1]), "center"),
        (lambda: Cuboid([0, 0, 0], [0.1, 0.1, 0.1], [0, 0, 0, 0]), "quat"),
        (lambda: Cylinder([0, 0, 0], -0.1, 0.2), "radius"),
        (lambda: Cylinder([0, 0, 0], 0.1, float("nan")), "height"),
        (lambda: Obstacles(cuboid_centers=np.zeros((2, 3)), cuboid_dims=-np.ones((2, 3)), cuboid_quats=np.eye(4)[:2]), "cuboid_dims"),
        (lambda: Obstacles(cuboid_centers=np.zeros((2, 3)), cuboid_dims=np.ones((1, 3)), cuboid_quats=np.eye(4)[:2]), "cuboid_dims"),
        (lambda: Obstacles(cylinder_centers=[[0, 0, np.nan]], cylinder_radii=[0.1], cylinder_heights=[0.1], cylinder_quats=[[1, 0, 0, 0]]), "cylinder_centers"),
    ],
)
def test_bad_input_names_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_sdf_rejects_bad_points():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Cuboid([0, 0, 0], [1, 1, 1]).sdf(np.zeros((4, 2)))
