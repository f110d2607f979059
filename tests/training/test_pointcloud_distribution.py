"""The point clouds' distribution: obstacle counts per primitive are those of the reference's
two-stage rule (int(area share × n) + 500 points per primitive, then n of their union without
replacement), every point is uniform on its primitive's surface, robot and target points are uniform
rows of their pools, and the compiled and numpy paths give the same points."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from training.pointcloud import REFERENCE_EXTRA_POINTS, FaceTable, PointCloudSampler

_ID = [1.0, 0.0, 0.0, 0.0]


def _table(cuboids, cylinders) -> FaceTable:
    """One scene: cuboids [(centre, dims)], cylinders [(centre, radius, height)], axis-aligned."""
    cc = np.array([[c for c, _ in cuboids]], np.float64)
    cd = np.array([[d for _, d in cuboids]], np.float64)
    yc = np.array([[c for c, _, _ in cylinders]], np.float64).reshape(1, len(cylinders), 3)
    yr = np.array([[r for _, r, _ in cylinders]], np.float64).reshape(1, len(cylinders))
    yh = np.array([[h for _, _, h in cylinders]], np.float64).reshape(1, len(cylinders))
    return FaceTable.from_arrays(cc, cd, np.array([[_ID] * len(cuboids)]), yc, yr, yh,
                                 np.array([[_ID] * len(cylinders)]).reshape(1, len(cylinders), 4))


# a 1.2 × 0.8 × 0.02 table top, a 5 cm cube and a small cylinder, 1 m apart along x
_CUBOIDS = [((0.0, 0.0, 0.0), (1.2, 0.8, 0.02)), ((2.0, 0.0, 0.0), (0.05, 0.05, 0.05))]
_CYLINDERS = [((3.0, 0.0, 0.0), 0.04, 0.12)]


def _areas() -> np.ndarray:
    areas = [2 * (d[0] * d[1] + d[1] * d[2] + d[0] * d[2]) for _, d in _CUBOIDS]
    areas += [2 * np.pi * r * r + 2 * np.pi * r * h for _, r, h in _CYLINDERS]
    return np.array(areas)


def _reference_counts(n: int, draws: int, rng: np.random.Generator) -> np.ndarray:
    """The reference loader literally: c_p points per primitive, then n of the union without replacement."""
    area = _areas()
    union = (area / area.sum() * n).astype(int) + REFERENCE_EXTRA_POINTS
    label = np.repeat(np.arange(len(union)), union)
    return np.stack([np.bincount(label[rng.choice(label.size, n, replace=False)], minlength=len(union))
                     for _ in range(draws)])


@pytest.mark.parametrize("fast", [True, False])
def test_reference_counts_per_primitive_match_the_two_stage_rule(fast):
    n, draws = 4096, 400
    table = _table(_CUBOIDS, _CYLINDERS)
    pts = table.sample(np.zeros(draws, np.int64), n, np.random.default_rng(1), fast=fast, allocation="reference")
    ours = np.stack([np.bincount(np.digitize(p[:, 0], [1.0, 2.5]), minlength=3) for p in pts])
    ref = _reference_counts(n, draws, np.random.default_rng(2))
    area = _areas()
    union = (area / area.sum() * n).astype(int) + REFERENCE_EXTRA_POINTS
    share = union / union.sum()
    # hypergeometric variance: n π (1 − π) (M − n) / (M − 1) — a draw with replacement (multinomial)
    # would give (M − 1) / (M − n) ≈ 3.7 times as much here
    var = n * share * (1 - share) * (union.sum() - n) / (union.sum() - 1)
    for got in (ours, ref):
        assert np.all(got.sum(1) == n)
        np.testing.assert_array_less(np.abs(got.mean(0) - n * share), 4 * np.sqrt(var / draws))
        ratio = got.var(0, ddof=1) / var
        assert np.all((ratio > 0.75) & (ratio < 1.33)), ratio
    ratio = ours.var(0, ddof=1) / ref.var(0, ddof=1)
    assert np.all((ratio > 0.7) & (ratio < 1.43)), ratio
    assert ours[:, 1].min() > 300  # the 5 cm cube: ≈ 387 of 4096 (area-weighted: ≈ 30)


def test_area_allocation_is_a_multinomial_over_primitives():
    n, draws = 1024, 400
    table = _table(_CUBOIDS, _CYLINDERS)
    counts = table.primitive_counts(np.zeros(draws, np.int64), n, np.random.default_rng(3), allocation="area")
    share = _areas() / _areas().sum()
    assert np.all(counts.sum(1) == n)
    np.testing.assert_array_less(np.abs(counts.mean(0) - n * share), 4 * np.sqrt(n * share * (1 - share) / draws) + 1e-9)
    ratio = counts.var(0, ddof=1) / (n * share * (1 - share))
    assert 0.75 < ratio[0] < 1.33


def _uniform(x, lo, hi) -> float:
    return stats.kstest((np.asarray(x) - lo) / (hi - lo), "uniform").pvalue


@pytest.mark.parametrize("fast", [True, False])
def test_points_are_uniform_on_each_primitive_surface(fast):
    d = np.array([0.1, 0.2, 0.4])
    r, h = 0.1, 0.3
    table = _table([((0.0, 0.0, 0.0), tuple(d))], [((1.0, 0.0, 0.0), r, h)])
    pts = table.sample(np.zeros(40, np.int64), 2048, np.random.default_rng(5), fast=fast, allocation="reference")
    pts = pts.reshape(-1, 3).astype(np.float64)
    box, cyl = pts[pts[:, 0] < 0.5], pts[pts[:, 0] > 0.5] - [1.0, 0.0, 0.0]
    # cuboid: on the surface, faces by area, uniform within each face
    on = np.isclose(np.abs(box), d / 2, atol=1e-6)
    assert np.all(on.sum(1) >= 1) and np.all(np.abs(box) <= d / 2 + 1e-6)
    face = np.argmax(on, axis=1) * 2 + (np.take_along_axis(box, np.argmax(on, 1)[:, None], 1)[:, 0] < 0)
    area = np.repeat([d[1] * d[2], d[0] * d[2], d[0] * d[1]], 2)
    assert stats.chisquare(np.bincount(face, minlength=6), area / area.sum() * len(box)).pvalue > 1e-3
    for k in range(3):
        i, j = [m for m in range(3) if m != k]
        sel = face // 2 == k
        assert _uniform(box[sel, i], -d[i] / 2, d[i] / 2) > 1e-3 and _uniform(box[sel, j], -d[j] / 2, d[j] / 2) > 1e-3
    # cylinder: caps and side by area; a cap uniform on the disc, the side uniform in angle and height
    rad = np.hypot(cyl[:, 0], cyl[:, 1])
    cap = np.isclose(np.abs(cyl[:, 2]), h / 2, atol=1e-6)
    assert np.all(cap | np.isclose(rad, r, atol=1e-6)) and np.all(rad <= r + 1e-6)
    expect = np.array([2 * np.pi * r * r, 2 * np.pi * r * h]) / (2 * np.pi * r * (r + h)) * len(cyl)
    assert stats.chisquare([cap.sum(), (~cap).sum()], expect).pvalue > 1e-3
    angle = np.arctan2(cyl[:, 1], cyl[:, 0])
    assert _uniform((rad[cap] / r) ** 2, 0, 1) > 1e-3 and _uniform(angle[cap], -np.pi, np.pi) > 1e-3
    assert _uniform(angle[~cap], -np.pi, np.pi) > 1e-3 and _uniform(cyl[~cap, 2], -h / 2, h / 2) > 1e-3
    assert abs(np.mean(cyl[cap, 2] > 0) - 0.5) < 0.05


def test_compiled_and_numpy_obstacle_points_agree():
    table = _table(_CUBOIDS, _CYLINDERS + [((4.0, 0.5, 0.2), 0.15, 0.05)])
    scene = np.zeros(64, np.int64)
    for allocation in ("reference", "area"):
        a = table.sample(scene, 1000, np.random.default_rng(7), fast=True, allocation=allocation)
        b = table.sample(scene, 1000, np.random.default_rng(7), fast=False, allocation=allocation)
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)
    out = np.full((64, 1000, 4), np.nan, np.float32)
    table.sample(scene, 1000, np.random.default_rng(7), out=out, allocation="area")
    np.testing.assert_array_equal(out[..., :3], a)
    assert np.all(out[..., 3] == 1.0)


def test_robot_and_target_points_are_uniform_rows_of_their_pools():
    """Each link keeps its fixed share; within it every pool row is equally likely (chi-square)."""
    rng = np.random.default_rng(0)
    local = rng.normal(size=(30, 3))
    link = np.repeat([0, 2, 5], [5, 10, 15])
    sampler = PointCloudSampler(num_robot=60, num_obstacle=0, num_target=16, robot_pool=(local, link),
                                target_pool=local[:7])
    b = 2000
    frames = np.broadcast_to(np.eye(4), (b, 11, 4, 4))
    for fast in (True, False):
        sampler.fast = fast
        pts = sampler.robot(np.zeros((b, 7)), np.random.default_rng(1), frames=frames)
        row = np.argmin(np.linalg.norm(pts[..., None, :] - local[None, None].astype(np.float32), axis=-1), axis=-1)
        start = 0
        for k, _, m in sampler._links:
            rows = row[:, start : start + m]
            pool_rows = np.flatnonzero(link == k)
            assert np.all(np.isin(rows, pool_rows))
            assert stats.chisquare(np.bincount(rows.ravel(), minlength=30)[pool_rows]).pvalue > 1e-3
            start += m
        tgt = sampler.target(np.broadcast_to(np.eye(4), (b, 4, 4)), np.random.default_rng(2))
        trow = np.argmin(np.linalg.norm(tgt[..., None, :] - local[None, None, :7].astype(np.float32), axis=-1), axis=-1)
        assert stats.chisquare(np.bincount(trow.ravel(), minlength=7)).pvalue > 1e-3


def test_points_are_a_pure_function_of_the_generator_state():
    table = _table(_CUBOIDS, _CYLINDERS)
    local = np.random.default_rng(0).normal(size=(30, 3))
    sampler = PointCloudSampler(num_robot=256, num_obstacle=512, num_target=32,
                                robot_pool=(local, np.repeat([0, 3], 15)), target_pool=local[:9])
    q = np.zeros((8, 7))
    frames = np.broadcast_to(np.eye(4), (8, 4, 4))
    scene = np.zeros(8, np.int64)
    a = sampler.sample(q, frames, table, scene, np.random.default_rng(11))
    b = sampler.sample(q, frames, table, scene, np.random.default_rng(11))
    c = sampler.sample(q, frames, table, scene, np.random.default_rng(12))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[:, :, :3], c[:, :, :3])
    np.testing.assert_array_equal(a[..., 3], np.broadcast_to(sampler.labels(), (8, 800)))


def test_split_hypergeometric_bounds_and_padding():
    from training.pointcloud import _split_hypergeometric

    rng = np.random.default_rng(4)
    assert np.all(_split_hypergeometric(np.array([[600], [5000]]), 512, rng) == 512)
    union = np.array([[0, 700, 0, 510, 9000], [530, 0, 0, 0, 0]] * 50)
    got = _split_hypergeometric(union, 530, rng)
    assert got.shape == union.shape and np.all(got.sum(1) == 530)
    assert np.all((got >= 0) & (got <= union)) and np.all(got[union == 0] == 0)
    # the mean share of each kind is n · union / Σ union
    np.testing.assert_allclose(got[::2].mean(0), 530 * union[0] / union[0].sum(), atol=6)


def test_rows_scatter_samples_into_their_rows():
    table = _table(_CUBOIDS, _CYLINDERS)
    local = np.random.default_rng(0).normal(size=(20, 3))
    sampler = PointCloudSampler(num_robot=32, num_obstacle=64, num_target=8,
                                robot_pool=(local, np.repeat([0, 3], 10)), target_pool=local[:5])
    q, frames, scene = np.zeros((4, 7)), np.broadcast_to(np.eye(4), (4, 4, 4)), np.zeros(4, np.int64)
    for fast in (True, False):
        sampler.fast = fast
        dense = sampler.sample(q, frames, table, scene, np.random.default_rng(3))
        out = np.full((6, 104, 4), -1.0, np.float32)
        sampler.sample(q, frames, table, scene, np.random.default_rng(3), out=out, rows=np.array([5, 0, 2, 3]))
        np.testing.assert_array_equal(out[[5, 0, 2, 3]], dense)
        assert np.all(out[[1, 4]] == -1.0)
    with pytest.raises(ValueError, match="rows"):
        table.sample(scene, 64, np.random.default_rng(0), out=np.empty((6, 64, 3), np.float32))
    with pytest.raises(ValueError, match="rows"):
        table.sample(scene, 64, np.random.default_rng(0), out=np.empty((4, 64, 3), np.float32), rows=np.array([0, 1, 2, 4]))
