"""The checkers of one scene, each built once: the one cache the candidates and both experts share.

A scene (one :class:`~robot.primitives.Obstacles` object) at one finger opening needs the same few
checkers in several places: the scene's start/target candidates (scenes/candidates.py), the Global
expert's planning checker and verification, the Hybrid expert's gripper checker and verification.
:class:`SceneCheckers` builds each of them on first use and keeps it:

- :attr:`SceneCheckers.spheres`: the planning sphere model, ``SphereChecker(obstacles,
  finger_width=w, mesh_fingers=w != FINGER_WIDTH)`` (at an opening other than the paper's, contacts
  of the finger spheres alone are decided by the meshes: open grasps sit a few mm from their
  object; robot.collision.spheres);
- :attr:`SceneCheckers.screen`: the verification's self screen, a SphereChecker testing every link
  pair the mesh checkers test (``robot.collision.pairs.MESH_SELF_COLLISION_IGNORE``), the same
  checker as ``experts.verify.self_screen_checker``;
- :attr:`SceneCheckers.ensemble`: the pybullet + FCL mesh ensemble (``CollisionEnsemble``);
- :meth:`SceneCheckers.get`: any other per-scene object by name, from a factory the caller
  passes (the Hybrid expert's gripper checker and fabric, the Global expert's configured planning
  checker live in experts/, which robot/ does not import).

Identity is (obstacles object, finger width): :meth:`SceneCheckers.serves` tells whether a cache
may be reused for a request (the pairs of one scene share their Obstacles object), so a caller keeps
its last SceneCheckers and builds a new one when another scene comes. Nothing here holds state at
module level.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from robot.constants import FINGER_WIDTH
from robot.kinematics import check_finger_width

__all__ = ["SceneCheckers"]


class SceneCheckers:
    """Lazily built checkers for one obstacle set at one finger opening.

    Args:
        obstacles: the scene, a robot.primitives.Obstacles in the robot base frame.
        finger_width: opening of each finger [m], in robot.kinematics.FINGER_WIDTH_RANGE
            (default 0.025, the paper's).

    Raises:
        ValueError: finger_width outside the range.
    """

    def __init__(self, obstacles, finger_width: float = FINGER_WIDTH) -> None:
        self.obstacles = obstacles
        self.finger_width = check_finger_width(finger_width)
        self._built: dict[str, Any] = {}
        #: per name, CPU seconds its build took (process time) and `get` calls for it (a caller
        #: handed this cache can tell which objects it reused and what they cost their builder)
        self.build_cpu_s: dict[str, float] = {}
        self.hits: dict[str, int] = {}

    def serves(self, obstacles, finger_width: float) -> bool:
        """True if this cache is for the very `obstacles` object (identity, not equality) at `finger_width` [m]."""
        return self.obstacles is obstacles and self.finger_width == finger_width

    def get(self, name: str, build: Callable[[], Any]) -> Any:
        """The object cached under `name`, made by ``build()`` on the first call (later calls ignore `build`)."""
        self.hits[name] = self.hits.get(name, 0) + 1
        if name not in self._built:
            cpu0 = time.process_time()
            self._built[name] = build()
            self.build_cpu_s[name] = time.process_time() - cpu0
        return self._built[name]

    def peek(self, name: str) -> Any | None:
        """The object cached under `name` if it was built, else None (builds nothing)."""
        return self._built.get(name)

    @property
    def spheres(self):
        """The planning SphereChecker (mesh-decided finger contacts off the default opening)."""
        from robot.collision.spheres import SphereChecker

        w = self.finger_width
        return self.get("spheres", lambda: SphereChecker(self.obstacles, finger_width=w, mesh_fingers=w != FINGER_WIDTH,
                                                         ensemble_factory=lambda: self.ensemble))

    @property
    def screen(self):
        """The self screen of verification: a SphereChecker over the mesh checkers' link pairs."""
        from robot.collision.pairs import MESH_SELF_COLLISION_IGNORE
        from robot.collision.spheres import SphereChecker

        return self.get("screen", lambda: SphereChecker(
            self.obstacles, self_collision_ignore=MESH_SELF_COLLISION_IGNORE, finger_width=self.finger_width))

    @property
    def ensemble(self):
        """The pybullet + FCL CollisionEnsemble (no sphere screen)."""
        from robot.collision.ensemble import CollisionEnsemble

        return self.get("ensemble", lambda: CollisionEnsemble(self.obstacles, finger_width=self.finger_width))

    def close(self) -> None:
        """Release what holds outside resources (the ensemble's pybullet bodies); safe to call twice.
        A later use builds the checker again."""
        ensemble = self._built.pop("ensemble", None)
        if ensemble is not None:
            ensemble.close()
