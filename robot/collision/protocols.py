"""The interface every collision checker of robot/collision/ offers, as a small Protocol.

:class:`~robot.collision.spheres.SphereChecker`, :class:`~robot.collision.pybullet_checker.PybulletChecker`
and :class:`~robot.collision.fcl_checker.FclChecker` satisfy :class:`CollisionChecker`;
:class:`~robot.collision.ensemble.CollisionEnsemble` adds a ``mode`` argument ("any" | "all") to
the same three queries. Configurations are joint positions [rad], shape (7,) or (B, 7); answers are
bool arrays of shape (B,) (True: in collision).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["CollisionChecker"]


@runtime_checkable
class CollisionChecker(Protocol):
    """Batched collision queries of the Panda against one set of obstacles."""

    def env_collision(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool: any robot link touches an obstacle."""
        ...

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool: two non-ignored links touch (robot.collision.pairs)."""
        ...

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """(B,) bool: env_collision or self_collision."""
        ...
