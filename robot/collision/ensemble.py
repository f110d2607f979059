"""The collision ensemble: pybullet and FCL on the URDF collision meshes, optionally screened by spheres.

Semantics (also in docs/collision.md):

- ``mode="any"`` (strict; dataset verification, IK candidate checks): a configuration is in
  collision if *either* mesh checker reports a collision.
- ``mode="all"`` (the paper's metric semantics): in collision only if *both* mesh checkers agree.
- ``screen=True``: configurations whose sphere model is free of the obstacles are declared
  env-free without running the mesh checkers. This is exact for ``any`` and ``all`` because the
  sphere model contains every link's collision hull (sphere-free ⇒ mesh-free; see
  robot/fit_spheres.py and the conservativeness test). It is not used for self collision: the
  sphere model ignores more link pairs than the mesh checkers do.
"""

from __future__ import annotations

import numpy as np

from robot.collision.fcl_checker import FclChecker
from robot.collision.pybullet_checker import PybulletChecker
from robot.constants import FINGER_WIDTH
from robot.kinematics import as_batch, check_finger_width
from robot.primitives import Obstacles

__all__ = ["CollisionEnsemble", "MODES"]

MODES = ("any", "all")


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


class CollisionEnsemble:
    """pybullet + FCL mesh checkers for one scene.

    Args:
        obstacles: the scene (base frame).
        screen: run the sphere model first and skip the mesh checkers for sphere-free configurations.
        finger_width: opening of each finger [m] for every checker, in robot.kinematics.FINGER_WIDTH_RANGE.
    """

    def __init__(self, obstacles: Obstacles, screen: bool = False, *, finger_width: float = FINGER_WIDTH):
        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be robot.primitives.Obstacles, got {type(obstacles).__name__}")
        self.obstacles = obstacles
        self.finger_width = check_finger_width(finger_width)
        self.pybullet = PybulletChecker(obstacles, finger_width=self.finger_width)
        self.fcl = FclChecker(obstacles, finger_width=self.finger_width)
        self.screen = bool(screen)
        self._spheres = None

    @property
    def spheres(self):
        """The SphereChecker used for screening (built on first use)."""
        if self._spheres is None:
            from robot.collision.spheres import SphereChecker

            self._spheres = SphereChecker(self.obstacles, finger_width=self.finger_width)
        return self._spheres

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """Switch every checker to another scene."""
        self.obstacles = obstacles
        self.pybullet.set_obstacles(obstacles)
        self.fcl.set_obstacles(obstacles)
        self._spheres = None

    def close(self) -> None:
        """Remove the obstacle body from this process's pybullet client."""
        self.pybullet.close()

    def _combine(self, first, second, qb: np.ndarray, mode: str) -> np.ndarray:
        a = first(qb)
        if mode == "any":
            rest = ~a
            if rest.any():
                a[rest] = second(qb[rest])
            return a
        hit = a.copy()
        if hit.any():
            hit[a] = second(qb[a])
        return hit

    def env_collision(self, q: np.ndarray, mode: str = "any") -> np.ndarray:
        """Robot-obstacle collision per configuration, q (B, 7) [rad] -> bool (B,).

        Args:
            mode: "any" (either mesh checker) or "all" (both mesh checkers).
        """
        _check_mode(mode)
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        todo = np.ones(len(qb), dtype=bool)
        if len(self.obstacles) == 0:
            todo[:] = False
        elif self.screen:
            todo = self.spheres.env_collision(qb)
        if todo.any():
            out[todo] = self._combine(self.pybullet.env_collision, self.fcl.env_collision, qb[todo], mode)
        return out[0] if single else out

    def self_collision(self, q: np.ndarray, mode: str = "any") -> np.ndarray:
        """Link-link collision per configuration, q (B, 7) -> bool (B,); mode as in env_collision."""
        _check_mode(mode)
        qb, single = as_batch(q)
        out = self._combine(self.pybullet.self_collision, self.fcl.self_collision, qb, mode)
        return out[0] if single else out

    def in_collision(self, q: np.ndarray, mode: str = "any") -> np.ndarray:
        """env_collision(q, mode) or self_collision(q, mode), bool (B,)."""
        qb, single = as_batch(q)
        out = self.self_collision(qb, mode)
        free = ~out
        if free.any():
            out[free] = self.env_collision(qb[free], mode)
        return out[0] if single else out
