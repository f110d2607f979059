"""Dresser scenes: a dresser on the ground facing the robot, drawers from a recursive split of its
front, two drawers opened (the start drawer fully, the target drawer partly).

Dresser frame: origin at the centre of its footprint on the ground, x along the width, y along the
depth with the drawers sliding out towards +y, z up. T_dresser_in_base = (Rz(yaw), (x, y, 0));
yaw ≈ π/2 turns +y towards −x, i.e. towards the robot.

Boxes: 5 dresser walls (sides, top, bottom, back; ``wall_thickness``) and 5 per drawer (face
``face_thickness``; bottom, sides and back ``drawer_wall_thickness``).
"""

from __future__ import annotations

import numpy as np

from robot.transforms import make_pose, rot_z
from scenes.config import MAX_CUBOIDS, DresserConfig
from scenes.primitives import Cuboid, Obstacles
from scenes.problem import Region, Scene
from scenes.volumes import box_from_bounds

__all__ = ["generate_dresser", "split_cells"]


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def split_cells(cfg: DresserConfig, cell: tuple[float, float, float, float], rng: np.random.Generator,
                level: int = 0) -> list[tuple[float, float, float, float]]:
    """Recursive split of the front rectangle (x0, x1, z0, z1) into drawer cells.

    A cell splits with probability ``p_split · split_decay**level`` unless both its width and height
    are below ``min_split_size``; the direction is drawn among the extents ≥ min_split_size, the
    position at U(split_fraction) of that extent.
    """
    x0, x1, z0, z1 = cell
    w, h = x1 - x0, z1 - z0
    allowed = [d for d, ext in (("x", w), ("z", h)) if ext >= cfg.min_split_size]
    p = cfg.p_split * cfg.split_decay**level
    if not allowed or rng.random() >= p:
        return [cell]
    direction = allowed[int(rng.integers(len(allowed)))]
    f = _u(rng, cfg.split_fraction)
    if direction == "x":
        xm = x0 + f * w
        parts = [(x0, xm, z0, z1), (xm, x1, z0, z1)]
    else:
        zm = z0 + f * h
        parts = [(x0, x1, z0, zm), (x0, x1, zm, z1)]
    return [c for part in parts for c in split_cells(cfg, part, rng, level + 1)]


def _covers(upper, lower) -> bool:
    """Whether cell `upper` lies above cell `lower` with overlapping x extents (an open upper
    drawer would then hang over the lower one's opening)."""
    return upper[2] >= lower[3] - 1e-9 and min(upper[1], lower[1]) - max(upper[0], lower[0]) > 1e-9


def _drawer_bounds(cfg: DresserConfig, cell, depth: float, opening: float):
    """Bounds (lo (3,), hi (3,)) in the dresser frame of the 5 boxes and the interior of the drawer
    in cell (x0, x1, z0, z1), pulled out by `opening` [m] along +y."""
    c, w, f = cfg.drawer_clearance, cfg.drawer_wall_thickness, cfg.face_thickness
    x0, x1, z0, z1 = cell[0] + c, cell[1] - c, cell[2] + c, cell[3] - c
    front = depth / 2 + opening  # outer surface of the face
    yb1 = front - f  # body front (behind the face)
    yb0 = yb1 - (cfg.drawer_depth_fraction * depth - f)  # body back
    boxes = [
        ([x0, front - f, z0], [x1, front, z1]),  # face
        ([x0, yb0, z0], [x1, yb1, z0 + w]),  # bottom
        ([x0, yb0, z0], [x0 + w, yb1, z1]),  # left wall
        ([x1 - w, yb0, z0], [x1, yb1, z1]),  # right wall
        ([x0 + w, yb0, z0 + w], [x1 - w, yb0 + w, z1]),  # back wall
    ]
    interior = ([x0 + w, yb0 + w, z0 + w], [x1 - w, yb1, z1])
    return boxes, interior


def _exposed_bounds(cfg: DresserConfig, cell, depth: float, opening: float, hidden_to: float | None):
    """Bounds in the dresser frame where targets of this drawer are drawn, or None if empty: the
    interior in front of the dresser (and in front of y = `hidden_to`, the front of an open drawer
    hanging over it), shrunk by target_margin horizontally, target_depth below the rim and at least
    target_min_height above the floor."""
    (ilo, ihi) = _drawer_bounds(cfg, cell, depth, opening)[1]
    m = cfg.target_margin
    y_from = depth / 2 if hidden_to is None else max(depth / 2, hidden_to)
    floor = ilo[2] + cfg.target_min_height
    lo = np.array([ilo[0] + m, max(ilo[1], y_from) + m, max(floor, ihi[2] - cfg.target_depth[1])])
    hi = np.array([ihi[0] - m, ihi[1] - m, ihi[2] - cfg.target_depth[0]])
    return (lo, hi) if np.all(hi >= lo) else None


def _draw_layout(cfg: DresserConfig, inner, rng: np.random.Generator):
    """Drawer cells of the front rectangle `inner` (x0, x1, z0, z1): split_cells redrawn until it
    gives at least min_drawers cells, at most layout_attempts times -> (cells, draws used)."""
    from scenes.exceptions import SceneRejected

    for draw in range(cfg.layout_attempts):
        cells = split_cells(cfg, inner, rng)
        if len(cells) >= cfg.min_drawers:
            return cells, draw + 1
    raise SceneRejected("too_few_drawers", f"no layout with {cfg.min_drawers} drawers in {cfg.layout_attempts} draws")


def _dresser_walls(W: float, D: float, H: float, t: float, frame: np.ndarray) -> list[Cuboid]:
    """The 5 dresser walls (two sides, top, bottom, back) of width W, depth D, height H and
    thickness t [m], placed by T_dresser_in_base `frame` (4, 4)."""
    return [
        box_from_bounds([-W / 2, -D / 2, 0], [-W / 2 + t, D / 2, H], frame),
        box_from_bounds([W / 2 - t, -D / 2, 0], [W / 2, D / 2, H], frame),
        box_from_bounds([-W / 2 + t, -D / 2, H - t], [W / 2 - t, D / 2, H], frame),
        box_from_bounds([-W / 2 + t, -D / 2, 0], [W / 2 - t, D / 2, t], frame),
        box_from_bounds([-W / 2 + t, -D / 2, t], [W / 2 - t, -D / 2 + t, H - t], frame),
    ]


def _exposed(cfg: DresserConfig, cells, D: float, i: int, opening: float, other: int, other_opening: float):
    """Target bounds of drawer i open by `opening` [m] while drawer `other` is open by `other_opening`
    (hiding part of i when it hangs over it), or None."""
    hidden = D / 2 + other_opening if _covers(cells[other], cells[i]) else None
    return _exposed_bounds(cfg, cells[i], D, opening, hidden)


def _choose_drawers(cfg: DresserConfig, cells, D: float, travel: float, rng: np.random.Generator):
    """(start drawer, target drawer, target opening fraction).

    The start drawer opens fully (`travel` [m]), the target drawer by a fraction of its travel. The
    pair is drawn uniformly among the ordered pairs that leave room for targets in both drawers at
    some fraction of target_open_fraction (a grid of 11), then the fraction by rejection from
    U(target_open_fraction).
    """
    from scenes.exceptions import SceneRejected

    def admissible(a: int, b: int, frac: float) -> bool:
        return (_exposed(cfg, cells, D, a, travel, b, frac * travel) is not None
                and _exposed(cfg, cells, D, b, frac * travel, a, travel) is not None)

    n = len(cells)
    grid = np.linspace(cfg.target_open_fraction[0], cfg.target_open_fraction[1], 11)
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b and any(admissible(a, b, f) for f in grid)]
    if not pairs:
        raise SceneRejected("no_open_drawers", f"no two of {n} drawers leave room for targets when open")
    start, target = pairs[int(rng.integers(len(pairs)))]
    for _ in range(100):
        frac = _u(rng, cfg.target_open_fraction)
        if admissible(start, target, frac):
            return start, target, frac
    return start, target, float(next(f for f in grid if admissible(start, target, f)))


def _drawers(cfg: DresserConfig, cells, D: float, openings: list[float], frame: np.ndarray):
    """Per drawer, its 5 boxes and its interior (the support volume ``drawer_i``), in the base frame
    -> (boxes, volumes, names)."""
    boxes: list[Cuboid] = []
    volumes, names = [], []
    for i, cell in enumerate(cells):
        parts, (ilo, ihi) = _drawer_bounds(cfg, cell, D, openings[i])
        boxes += [box_from_bounds(lo, hi, frame) for lo, hi in parts]
        volumes.append(box_from_bounds(ilo, ihi, frame))
        names.append(f"drawer_{i}")
    return boxes, volumes, names


def generate_dresser(config: DresserConfig, rng: np.random.Generator) -> Scene:
    """A dresser scene, a pure function of (config, rng state).

    Returns:
        Scene with one support volume per drawer (its interior, ``drawer_i``), two regions (the start
        drawer, fully open, and the target drawer, open by U(target_open_fraction) of its travel),
        and params: width, depth, height, x, y, yaw, cells [[x0, x1, z0, z1], ...] (dresser frame),
        start_drawer, target_drawer, openings, layout_draws.

    Raises:
        SceneRejected: no layout with min_drawers drawers, or no two drawers with room for targets.
    """
    from scenes.exceptions import SceneRejected

    cfg = config
    W, D, H = _u(rng, cfg.width), _u(rng, cfg.depth), _u(rng, cfg.height)
    x, y, yaw = _u(rng, cfg.x), _u(rng, cfg.y), _u(rng, cfg.yaw)
    t = cfg.wall_thickness
    cells, draws = _draw_layout(cfg, (-W / 2 + t, W / 2 - t, t, H - t), rng)
    if 5 + 5 * len(cells) >= MAX_CUBOIDS:  # rejected anyway by generate_scene: skip the rest
        raise SceneRejected("too_many_cuboids", f"{5 + 5 * len(cells)} cuboids (limit {MAX_CUBOIDS - 1})")
    frame = make_pose(rot_z(yaw), np.array([x, y, 0.0]))
    travel = cfg.drawer_depth_fraction * D - cfg.face_thickness  # full opening = the body's depth
    start, target, frac = _choose_drawers(cfg, cells, D, travel, rng)
    openings = [0.0] * len(cells)
    openings[start], openings[target] = travel, frac * travel
    drawer_boxes, volumes, names = _drawers(cfg, cells, D, openings, frame)
    ex_start = _exposed(cfg, cells, D, start, openings[start], target, openings[target])
    ex_target = _exposed(cfg, cells, D, target, openings[target], start, openings[start])
    regions = (
        Region(name=f"drawer_{start}", box=box_from_bounds(*ex_start, frame), volume=start),
        Region(name=f"drawer_{target}", box=box_from_bounds(*ex_target, frame), volume=target),
    )
    params = {
        "width": W, "depth": D, "height": H, "x": x, "y": y, "yaw": yaw,
        "cells": [list(map(float, c)) for c in cells],
        "num_drawers": len(cells),
        "start_drawer": start, "target_drawer": target,
        "openings": openings, "target_open_fraction": frac,
        "layout_draws": draws,
    }
    return Scene("dresser", Obstacles.from_primitives(_dresser_walls(W, D, H, t, frame) + drawer_boxes), params,
                 volumes=tuple(volumes), volume_names=tuple(names), regions=regions, task_regions=(0, 1), config=cfg)
