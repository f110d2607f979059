"""Tabletop scenes: an axis-aligned front table, an optional L-bend side table, the robot's mount
table and 3–14 boxes and cylinders standing on the task region.

Frame: the robot base (panda_link0) at the origin, x forward, z up. Tables span z from
``table_bottom_z`` to the table height h.
"""

from __future__ import annotations

import numpy as np

from robot.transforms import matrix_to_quat, rot_z
from scenes.config import TabletopConfig
from scenes.primitives import Cuboid, Cylinder, Obstacles
from scenes.problem import Scene
from scenes.volumes import box_from_bounds

__all__ = ["generate_tabletop"]


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _place_objects(cfg: TabletopConfig, region: tuple[float, float, float, float], h: float,
                   rng: np.random.Generator) -> list[dict]:
    """Objects standing on the region [x0, x1] × [y0, y1] at height h, with clearances.

    Each new centre is at least ``min_clearance`` from every earlier object's footprint circle and
    from the region's edges; its size is capped by that clearance, so footprints never overlap and
    no object overhangs the table.
    """
    x0, x1, y0, y1 = region
    lo_n, hi_n = int(cfg.num_objects[0]), int(cfg.num_objects[1])
    n = int(rng.integers(lo_n, hi_n + 1))
    objects: list[dict] = []
    centres = np.zeros((0, 2))
    radii = np.zeros(0)
    for _ in range(n):
        for _attempt in range(cfg.placement_attempts):
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            edge = min(c[0] - x0, x1 - c[0], c[1] - y0, y1 - c[1])
            gaps = np.linalg.norm(centres - c, axis=1) - radii if len(radii) else np.array([np.inf])
            clearance = min(edge, float(gaps.min()))
            if clearance < cfg.min_clearance:
                continue
            cylinder = bool(rng.random() < cfg.p_cylinder)
            hi_size = min(clearance, cfg.object_size[1])
            size = float(rng.uniform(cfg.object_size[0], max(cfg.object_size[0], hi_size)))
            height = _u(rng, cfg.object_height)
            if cylinder:
                obj = {"kind": "cylinder", "center": [float(c[0]), float(c[1]), h + height / 2], "radius": size,
                       "height": height, "yaw": 0.0}
                footprint = size
            else:
                yaw = _u(rng, cfg.box_yaw)
                obj = {"kind": "box", "center": [float(c[0]), float(c[1]), h + height / 2], "side": size,
                       "height": height, "yaw": yaw}
                footprint = size * np.sqrt(0.5)  # half diagonal of the square footprint
            # The size draw may exceed the clearance only if clearance < object_size[0]; skip then.
            if footprint > clearance + 1e-12:
                continue
            objects.append(obj)
            centres = np.vstack([centres, c])
            radii = np.append(radii, footprint)
            break
    return objects


def _object_primitive(obj: dict) -> Cuboid | Cylinder:
    if obj["kind"] == "cylinder":
        return Cylinder(center=obj["center"], radius=obj["radius"], height=obj["height"])
    q = matrix_to_quat(rot_z(obj["yaw"]))
    return Cuboid(center=obj["center"], dims=[obj["side"], obj["side"], obj["height"]], quat=q)


def generate_tabletop(config: TabletopConfig, rng: np.random.Generator) -> Scene:
    """A tabletop scene, a pure function of (config, rng state).

    Returns:
        Scene with params: height, lbend, front [x0, x1, y0, y1], side [x0, x1, y0, y1] or None,
        mount [x0, x1, y0, y1, top_z], task_region [x0, x1, y0, y1], task_fraction, objects (list of
        dicts: kind, center, side/radius, height, yaw).
    """
    cfg = config
    h = 0.0 if rng.random() < cfg.p_height_zero else _u(rng, cfg.height)
    fx0, fx1 = _u(rng, cfg.front_x_min), _u(rng, cfg.front_x_max)
    fy1 = _u(rng, cfg.front_y_max)
    lbend = bool(rng.random() < cfg.p_lbend)
    fy0 = _u(rng, cfg.front_y_min_lbend if lbend else cfg.front_y_min)
    z0 = cfg.table_bottom_z
    prims: list[Cuboid | Cylinder] = [box_from_bounds([fx0, fy0, z0], [fx1, fy1, h])]
    side = None
    if lbend:
        sy1 = _u(rng, cfg.side_y_max)
        sx1 = fx0
        sx0 = sx1 - _u(rng, cfg.side_x_extent)
        side = [sx0, sx1, fy0, sy1]
        if sx1 > sx0:
            prims.append(box_from_bounds([sx0, fy0, z0], [sx1, sy1, h]))
    mx0, mx1 = cfg.mount_x
    my0, my1 = cfg.mount_y
    mount_bottom = min(z0, cfg.mount_top_z - 0.02)
    prims.append(box_from_bounds([mx0, my0, mount_bottom], [mx1, my1, cfg.mount_top_z]))
    frac = _u(rng, cfg.task_fraction)
    region = (fx0, fx1, fy0, fy0 + frac * (fy1 - fy0))
    objects = _place_objects(cfg, region, h, rng)
    prims += [_object_primitive(o) for o in objects]
    params = {
        "height": h,
        "lbend": lbend,
        "front": [fx0, fx1, fy0, fy1],
        "side": side,
        "mount": [mx0, mx1, my0, my1, cfg.mount_top_z],
        "task_fraction": frac,
        "task_region": list(region),
        "objects": objects,
    }
    return Scene("tabletop", Obstacles.from_primitives(prims), params, config=cfg)
