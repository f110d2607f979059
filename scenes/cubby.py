"""Cubby scenes: a 2×2 cubby (7 boxes) with independent edges, yawed about its centre, pockets
open towards the robot; and the merged cubby, with the wall(s) between two pockets removed.

Cubby frame (before the yaw): the base frame's axes, the pockets open towards −x. Pockets are
indexed row-major, ``POCKETS = ("bottom_left", "bottom_right", "top_left", "top_right")`` with
left = +y. The fixture is yawed about the vertical axis through its bounding box's centre.
"""

from __future__ import annotations

import numpy as np

from robot.transforms import make_pose, rot_z
from scenes.config import CubbyConfig
from scenes.primitives import Cuboid, Obstacles
from scenes.problem import Region, Scene
from scenes.volumes import box_from_bounds, shrink

__all__ = ["POCKETS", "generate_cubby", "generate_merged_cubby", "merged_walls"]

POCKETS = ("bottom_left", "bottom_right", "top_left", "top_right")


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def merged_walls(a: int, b: int) -> tuple[str, ...]:
    """The walls removed to join pockets a and b (indices into POCKETS): same row -> the centre
    wall, same column -> the shelf, diagonal -> both."""
    ra, ca, rb, cb = a // 2, a % 2, b // 2, b % 2
    out = []
    if ra != rb:
        out.append("shelf")
    if ca != cb:
        out.append("centre_wall")
    return tuple(out)


def _draw(cfg: CubbyConfig, rng: np.random.Generator) -> dict:
    left, right = _u(rng, cfg.left_y), _u(rng, cfg.right_y)
    bottom, top = _u(rng, cfg.bottom_z), _u(rng, cfg.top_z)
    front = _u(rng, cfg.front_x)
    depth = _u(rng, cfg.depth)
    shelf, centre = _u(rng, cfg.shelf_z), _u(rng, cfg.centre_y)
    t = _u(rng, cfg.thickness)
    yaw = _u(rng, cfg.yaw)
    pockets = rng.choice(4, size=2, replace=False)
    return {
        "left": left, "right": right, "bottom": bottom, "top": top, "front": front,
        "back": front + depth, "depth": depth, "shelf": shelf, "centre": centre,
        "thickness": t, "yaw": yaw,
        "start_pocket": int(pockets[0]), "target_pocket": int(pockets[1]),
    }


def _box_maker(p: dict):
    """A function (lo (3,), hi (3,)) -> Cuboid for bounds given in the unrotated cubby frame, placed
    by T_cubby_in_base: the yaw about the vertical axis through the fixture's centre."""
    centre = np.array([(p["front"] + p["back"]) / 2, (p["left"] + p["right"]) / 2, (p["bottom"] + p["top"]) / 2])
    frame = make_pose(rot_z(p["yaw"]), centre)

    def box(lo, hi) -> Cuboid:
        return box_from_bounds(np.asarray(lo) - centre, np.asarray(hi) - centre, frame)

    return box


def _walls(p: dict, box) -> dict[str, Cuboid]:
    """The 7 boxes of the cubby by name (back, bottom, top, left, right, shelf, centre_wall)."""
    L, R, B, T = p["left"], p["right"], p["bottom"], p["top"]
    F, K, S, C, t = p["front"], p["back"], p["shelf"], p["centre"], p["thickness"]
    return {
        "back": box([K - t, R, B], [K, L, T]),
        "bottom": box([F, R, B], [K, L, B + t]),
        "top": box([F, R, T - t], [K, L, T]),
        "left": box([F, L - t, B], [K, L, T]),
        "right": box([F, R, B], [K, R + t, T]),
        "shelf": box([F, R + t, S - t / 2], [K - t, L - t, S + t / 2]),
        "centre_wall": box([F, C - t / 2, B + t], [K - t, C + t / 2, T - t]),
    }


def _pocket_bounds(p: dict, rows, cols):
    """Bounds (lo, hi) in the unrotated frame of the pockets in `rows` (0 bottom, 1 top) × `cols`
    (0 left, 1 right) taken together."""
    L, R, B, T = p["left"], p["right"], p["bottom"], p["top"]
    F, K, S, C, t = p["front"], p["back"], p["shelf"], p["centre"], p["thickness"]
    zr = ((B + t, S - t / 2), (S + t / 2, T - t))  # bottom, top row
    yc = ((C + t / 2, L - t), (R + t, C - t / 2))  # left, right column
    z0, z1 = min(zr[r][0] for r in rows), max(zr[r][1] for r in rows)
    y0, y1 = min(yc[c][0] for c in cols), max(yc[c][1] for c in cols)
    return [F, y0, z0], [K - t, y1, z1]


def _holes(removed: tuple[str, ...]) -> list[tuple[str, tuple[int, ...], tuple[int, ...]]]:
    """The holes (name, rows, cols) left when the walls `removed` are gone: the pockets they join."""
    if "shelf" in removed and "centre_wall" in removed:
        return [("all", (0, 1), (0, 1))]
    if "shelf" in removed:
        return [("left", (0, 1), (0,)), ("right", (0, 1), (1,))]
    if "centre_wall" in removed:
        return [("bottom", (0,), (0, 1)), ("top", (1,), (0, 1))]
    return [(POCKETS[i], (i // 2,), (i % 2,)) for i in range(4)]


def _volumes_and_regions(cfg: CubbyConfig, p: dict, removed: tuple[str, ...], box):
    """Support volumes (one per hole), their names, and one target region per pocket (the pocket
    shrunk by target_margin, pointing at the hole it belongs to)."""
    volumes, names, hole_of = [], [], {}
    for name, rows, cols in _holes(removed):
        volumes.append(box(*_pocket_bounds(p, rows, cols)))
        names.append(name)
        for r in rows:
            for c in cols:
                hole_of[2 * r + c] = len(volumes) - 1
    regions = []
    for i, name in enumerate(POCKETS):
        pocket = box(*_pocket_bounds(p, (i // 2,), (i % 2,)))
        sample = shrink(pocket, cfg.target_margin) or Cuboid(pocket.center, np.zeros(3), pocket.quat)
        regions.append(Region(name=name, box=sample, volume=hole_of[i]))
    return volumes, names, regions


def _build(scene_type: str, cfg: CubbyConfig, p: dict, removed: tuple[str, ...]) -> Scene:
    """The scene of drawn parameters `p` (see _draw) without the walls `removed`."""
    box = _box_maker(p)
    prims = [w for name, w in _walls(p, box).items() if name not in removed]
    volumes, names, regions = _volumes_and_regions(cfg, p, removed, box)
    params = dict(p)
    params["removed_walls"] = list(removed)
    params["pocket_dims"] = [regions[i].box.dims.tolist() for i in range(4)]
    return Scene(
        scene_type,
        Obstacles.from_primitives(prims),
        params,
        volumes=tuple(volumes),
        volume_names=tuple(names),
        regions=tuple(regions),
        task_regions=(p["start_pocket"], p["target_pocket"]),
        config=cfg,
    )


def generate_cubby(config: CubbyConfig, rng: np.random.Generator) -> Scene:
    """A 2×2 cubby; task problems join two distinct random pockets (``params['start_pocket']``,
    ``params['target_pocket']``, indices into POCKETS)."""
    return _build("cubby", config, _draw(config, rng), ())


def generate_merged_cubby(config: CubbyConfig, rng: np.random.Generator) -> Scene:
    """The cubby with the walls between its start and target pockets removed (see merged_walls);
    the support volumes are the holes after the merge."""
    p = _draw(config, rng)
    return _build("merged_cubby", config, p, merged_walls(p["start_pocket"], p["target_pocket"]))
