"""Obstacle primitives, re-exported from :mod:`robot.primitives` (robot/ never imports scenes/)."""

from __future__ import annotations

from robot.primitives import ARRAY_NAMES, Cuboid, Cylinder, Obstacles

__all__ = ["ARRAY_NAMES", "Cuboid", "Cylinder", "Obstacles"]
