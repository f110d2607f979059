"""Property tests of the generated geometry (no IK, no mesh checkers): every generated parameter
lies in its configured range over ≥ 500 scenes per type, a few empirical shares match the config,
the volumes are empty of obstacles, and the fixtures face the robot."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from robot.transforms import quat_to_matrix
from scenes import CubbyConfig, DresserConfig, SceneRejected, TabletopConfig, generate_scene, scene_config
from scenes.cubby import POCKETS, merged_walls
from scenes.generate import MAX_CUBOIDS
from scenes.volumes import contains, sample_in, shrink

N = 500
KNOWN_REASONS = {"too_many_cuboids", "too_many_cylinders", "no_open_drawers", "too_few_drawers"}


def _scenes(scene_type, n, config=None, seed0=0):
    out, reasons = [], Counter()
    for seed in range(seed0, seed0 + n):
        try:
            out.append(generate_scene(scene_type, config, np.random.default_rng(seed)))
        except SceneRejected as exc:
            reasons[exc.reason] += 1
    assert set(reasons) <= KNOWN_REASONS, reasons
    return out, reasons


def _within(value, r, tol=1e-12):
    return r[0] - tol <= value <= r[1] + tol


def _volume_is_empty(scene, box, rng, n=200):
    """No obstacle reaches into `box` shrunk by 1 mm."""
    inner = shrink(box, 1e-3)
    if inner is None:
        return True
    pts = sample_in(inner, n, rng)
    return bool(np.all(scene.obstacles.sdf(pts) > 0))


# ---- tabletop ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tabletops():
    scenes, reasons = _scenes("tabletop", 1500)
    assert not reasons
    return scenes


def test_tabletop_ranges(tabletops):
    cfg = TabletopConfig()
    for s in tabletops[:N]:
        p = s.params
        h = p["height"]
        assert h == 0.0 or _within(h, cfg.height)
        fx0, fx1, fy0, fy1 = p["front"]
        assert _within(fx0, cfg.front_x_min) and _within(fx1, cfg.front_x_max) and _within(fy1, cfg.front_y_max)
        assert _within(fy0, cfg.front_y_min_lbend if p["lbend"] else cfg.front_y_min)
        if p["lbend"]:
            sx0, sx1, sy0, sy1 = p["side"]
            assert sx1 == fx0 and sy0 == fy0 and _within(sy1, cfg.side_y_max)
            assert _within(sx1 - sx0, cfg.side_x_extent)
        else:
            assert p["side"] is None
        assert _within(p["task_fraction"], cfg.task_fraction)
        x0, x1, y0, y1 = p["task_region"]
        objs = p["objects"]
        assert cfg.num_objects[0] <= len(objs) <= cfg.num_objects[1]
        centres, radii = [], []
        for o in objs:
            assert _within(o["height"], cfg.object_height)
            assert o["center"][2] == pytest.approx(h + o["height"] / 2)  # stands on the table
            size = o["radius"] if o["kind"] == "cylinder" else o["side"]
            assert _within(size, cfg.object_size)
            if o["kind"] == "box":
                assert _within(o["yaw"], cfg.box_yaw)
            r = size if o["kind"] == "cylinder" else size * math.sqrt(0.5)
            cx, cy = o["center"][:2]
            assert x0 + r - 1e-9 <= cx <= x1 - r + 1e-9 and y0 + r - 1e-9 <= cy <= y1 - r + 1e-9  # on the table
            centres.append((cx, cy))
            radii.append(r)
        c, r = np.array(centres).reshape(-1, 2), np.array(radii)
        for j in range(1, len(r)):
            d = np.linalg.norm(c[:j] - c[j], axis=1)
            assert np.all(d - r[:j] >= cfg.min_clearance - 1e-9)  # 5 cm from every earlier object
            assert np.all(d - r[:j] - r[j] >= -1e-9)  # footprints never overlap
        n_obj = len(objs)
        assert s.obstacles.num_cuboids + s.obstacles.num_cylinders == n_obj + 2 + (1 if p["lbend"] and p["side"][0] < p["side"][1] else 0)
        assert s.obstacles.num_cylinders == sum(o["kind"] == "cylinder" for o in objs)


def test_tabletop_shares(tabletops):
    cfg = TabletopConfig()
    n = len(tabletops)
    zero = sum(s.params["height"] == 0.0 for s in tabletops) / n
    lbend = sum(s.params["lbend"] for s in tabletops) / n
    sd = lambda p: math.sqrt(p * (1 - p) / n)  # noqa: E731
    assert abs(zero - cfg.p_height_zero) < 4 * sd(cfg.p_height_zero), zero
    assert abs(lbend - cfg.p_lbend) < 4 * sd(cfg.p_lbend), lbend
    objs = [o for s in tabletops for o in s.params["objects"]]
    cyl = sum(o["kind"] == "cylinder" for o in objs) / len(objs)
    assert abs(cyl - cfg.p_cylinder) < 4 * math.sqrt(0.21 / len(objs)), cyl
    counts = Counter(len(s.params["objects"]) for s in tabletops)
    assert set(counts) == set(range(3, 15))  # every count of 3..14 occurs, nothing else
    # the non-zero heights spread over U(0, 0.4)
    hs = np.array([s.params["height"] for s in tabletops if s.params["height"] > 0])
    assert abs(hs.mean() - 0.2) < 0.02 and hs.max() > 0.38


def test_tabletop_paper_preset_allows_15_objects():
    scenes, _ = _scenes("tabletop", 300, scene_config("tabletop", "paper"))
    assert max(len(s.params["objects"]) for s in scenes) == 15


# ---- cubby ---------------------------------------------------------------------------------------
def _check_cubby_params(p, cfg: CubbyConfig):
    for key, r in (("left", cfg.left_y), ("right", cfg.right_y), ("bottom", cfg.bottom_z), ("top", cfg.top_z),
                   ("front", cfg.front_x), ("depth", cfg.depth), ("shelf", cfg.shelf_z), ("centre", cfg.centre_y),
                   ("thickness", cfg.thickness), ("yaw", cfg.yaw)):
        assert _within(p[key], r), (key, p[key], r)
    assert p["back"] == pytest.approx(p["front"] + p["depth"])
    assert p["start_pocket"] != p["target_pocket"]


@pytest.mark.parametrize("preset", ["reference", "paper"])
def test_cubby_ranges_and_pockets_face_the_robot(preset):
    cfg = scene_config("cubby", preset)
    scenes, reasons = _scenes("cubby", N, cfg)
    assert not reasons
    rng = np.random.default_rng(0)
    for i, s in enumerate(scenes):
        _check_cubby_params(s.params, cfg)
        assert s.obstacles.num_cuboids == 7 and s.obstacles.num_cylinders == 0
        assert len(s.volumes) == 4 and [r.name for r in s.regions] == list(POCKETS)
        yaw = s.params["yaw"]
        opening = quat_to_matrix(s.volumes[0].quat) @ np.array([-1.0, 0.0, 0.0])
        assert opening[0] < -math.cos(abs(yaw)) + 1e-9  # pockets open towards −x, the robot
        for r in s.regions:
            assert np.all(contains(s.volumes[r.volume], sample_in(r.box, 20, rng), margin=-1e-9))
        if i < 100:
            for v in s.volumes:
                assert _volume_is_empty(s, v, rng)


def test_merged_cubby_removes_the_walls_between_the_pockets():
    cfg = scene_config("merged_cubby")
    scenes, reasons = _scenes("merged_cubby", N, cfg)
    assert not reasons
    kinds = Counter()
    rng = np.random.default_rng(1)
    for i, s in enumerate(scenes):
        p = s.params
        _check_cubby_params(p, cfg)
        removed = merged_walls(p["start_pocket"], p["target_pocket"])
        assert tuple(p["removed_walls"]) == removed and removed
        kinds[removed] += 1
        assert s.obstacles.num_cuboids == 7 - len(removed)
        assert len(s.volumes) == (1 if len(removed) == 2 else 2)
        a, b = s.task_regions
        assert s.regions[a].volume == s.regions[b].volume  # start and target share one hole
        # consistent volumes: every pocket lies in its hole, and the holes are empty of walls
        for r in s.regions:
            assert np.all(contains(s.volumes[r.volume], sample_in(r.box, 20, rng), margin=-1e-9))
        if i < 100:
            for v in s.volumes:
                assert _volume_is_empty(s, v, rng)
    assert set(kinds) == {("shelf",), ("centre_wall",), ("shelf", "centre_wall")}


# ---- dresser -------------------------------------------------------------------------------------
def test_dresser_ranges_drawers_and_volumes():
    cfg = DresserConfig()
    scenes, reasons = _scenes("dresser", 700)
    assert len(scenes) >= N, reasons
    rng = np.random.default_rng(2)
    for i, s in enumerate(scenes):
        p = s.params
        for key in ("width", "depth", "height", "x", "y", "yaw"):
            assert _within(p[key], getattr(cfg, key)), key
        n = p["num_drawers"]
        assert n >= cfg.min_drawers and n == len(p["cells"]) == len(s.volumes)
        assert s.obstacles.num_cuboids == 5 + 5 * n < MAX_CUBOIDS
        # the cells tile the dresser's front inside the walls
        t = cfg.wall_thickness
        area = sum((c[1] - c[0]) * (c[3] - c[2]) for c in p["cells"])
        assert area == pytest.approx((p["width"] - 2 * t) * (p["height"] - 2 * t))
        for c in p["cells"]:
            w, h = c[1] - c[0], c[3] - c[2]
            assert w > 0 and h > 0
        # exactly two drawers open: the start one fully, the target one partly
        opened = [k for k, o in enumerate(p["openings"]) if o > 0]
        assert sorted(opened) == sorted([p["start_drawer"], p["target_drawer"]])
        travel = cfg.drawer_depth_fraction * p["depth"] - cfg.face_thickness
        assert p["openings"][p["start_drawer"]] == pytest.approx(travel)
        assert _within(p["target_open_fraction"], cfg.target_open_fraction)
        # on the ground, facing the robot: the drawers slide out towards −x
        zs = s.obstacles.cuboid_centers[:, 2] - 0.5 * np.abs(
            np.einsum("cij,cj->ci", s.obstacles.cuboid_rotations, s.obstacles.cuboid_dims))[:, 2]
        assert zs.min() == pytest.approx(0.0, abs=1e-9)
        out = quat_to_matrix(s.volumes[0].quat) @ np.array([0.0, 1.0, 0.0])
        assert out[0] < -math.cos(math.pi / 3) + 1e-9
        # targets regions lie in their drawer, 5 cm inside it horizontally and ≥ 5 cm below the rim
        for r in s.regions:
            vol = s.volumes[r.volume]
            pts = sample_in(r.box, 20, rng)
            assert np.all(contains(vol, pts, margin=-1e-9))
            local = (pts - vol.center) @ quat_to_matrix(vol.quat)
            assert np.all(np.abs(local[:, 0]) <= vol.dims[0] / 2 - cfg.target_margin + 1e-9)
            assert np.all(local[:, 2] <= vol.dims[2] / 2 - cfg.target_depth[0] + 1e-9)
            for other in s.negative_volumes(r.volume):
                assert not np.any(contains(other, pts))
        if i < 100:
            for k in opened:
                assert _volume_is_empty(s, s.volumes[k], rng)
    drawers = Counter(s.params["num_drawers"] for s in scenes)
    assert min(drawers) == 2 and max(drawers) >= 5


def test_rejections_have_reasons():
    # dressers with ≥ 40 boxes are rejected with a reason; splitting every cell forces it
    cfg = scene_config("dresser", p_split=1.0, split_decay=1.0, min_split_size=0.05)
    with pytest.raises(SceneRejected) as info:
        generate_scene("dresser", cfg, np.random.default_rng(0))
    assert info.value.reason == "too_many_cuboids"
    cfg = scene_config("dresser", p_split=0.0)
    with pytest.raises(SceneRejected, match="too_few_drawers"):
        generate_scene("dresser", cfg, np.random.default_rng(0))


def test_geometry_is_deterministic():
    for scene_type in ("tabletop", "cubby", "merged_cubby", "dresser"):
        for seed in range(5):
            try:
                a = generate_scene(scene_type, None, np.random.default_rng(seed)).to_dict()
            except SceneRejected as exc:
                with pytest.raises(SceneRejected, match=exc.reason):
                    generate_scene(scene_type, None, np.random.default_rng(seed))
                continue
            b = generate_scene(scene_type, None, np.random.default_rng(seed)).to_dict()
            assert a == b
        accepted = []
        for seed in range(100, 200):
            try:
                accepted.append(generate_scene(scene_type, None, np.random.default_rng(seed)).to_dict())
            except SceneRejected:
                continue
            if len(accepted) == 2:
                break
        assert accepted[0] != accepted[1]
