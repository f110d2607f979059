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


def _build(scene_type: str, cfg: CubbyConfig, p: dict, removed: tuple[str, ...]) -> Scene:
    L, R, B, T = p["left"], p["right"], p["bottom"], p["top"]
    F, K, S, C, t = p["front"], p["back"], p["shelf"], p["centre"], p["thickness"]
    centre = np.array([(F + K) / 2, (L + R) / 2, (B + T) / 2])
    # T_cubby_in_base: yaw about the vertical axis through the centre; boxes are given in a frame
    # whose origin is that centre.
    frame = make_pose(rot_z(p["yaw"]), centre)

    def box(lo, hi) -> Cuboid:
        return box_from_bounds(np.asarray(lo) - centre, np.asarray(hi) - centre, frame)

    walls = {
        "back": box([K - t, R, B], [K, L, T]),
        "bottom": box([F, R, B], [K, L, B + t]),
        "top": box([F, R, T - t], [K, L, T]),
        "left": box([F, L - t, B], [K, L, T]),
        "right": box([F, R, B], [K, R + t, T]),
        "shelf": box([F, R + t, S - t / 2], [K - t, L - t, S + t / 2]),
        "centre_wall": box([F, C - t / 2, B + t], [K - t, C + t / 2, T - t]),
    }
    prims = [w for name, w in walls.items() if name not in removed]
    # pocket bounds (x, y, z) per row / column in the unrotated frame
    zr = ((B + t, S - t / 2), (S + t / 2, T - t))  # bottom, top row
    yc = ((C + t / 2, L - t), (R + t, C - t / 2))  # left, right column
    x = (F, K - t)

    def bounds(rows, cols):
        z0, z1 = min(zr[r][0] for r in rows), max(zr[r][1] for r in rows)
        y0, y1 = min(yc[c][0] for c in cols), max(yc[c][1] for c in cols)
        return [x[0], y0, z0], [x[1], y1, z1]

    # holes: the pockets joined by the removed walls
    if "shelf" in removed and "centre_wall" in removed:
        holes = [("all", (0, 1), (0, 1))]
    elif "shelf" in removed:
        holes = [("left", (0, 1), (0,)), ("right", (0, 1), (1,))]
    elif "centre_wall" in removed:
        holes = [("bottom", (0,), (0, 1)), ("top", (1,), (0, 1))]
    else:
        holes = [(POCKETS[i], (i // 2,), (i % 2,)) for i in range(4)]
    volumes, names, hole_of = [], [], {}
    for name, rows, cols in holes:
        lo, hi = bounds(rows, cols)
        volumes.append(box(lo, hi))
        names.append(name)
        for r in rows:
            for c in cols:
                hole_of[2 * r + c] = len(volumes) - 1
    regions = []
    for i, name in enumerate(POCKETS):
        lo, hi = bounds((i // 2,), (i % 2,))
        pocket = box(lo, hi)
        sample = shrink(pocket, cfg.target_margin) or Cuboid(pocket.center, np.zeros(3), pocket.quat)
        regions.append(Region(name=name, box=sample, volume=hole_of[i]))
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
