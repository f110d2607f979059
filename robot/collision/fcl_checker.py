"""Mesh collision checks with python-fcl: BVH models of the URDF collision meshes.

Each link with a collision mesh becomes an `fcl.BVHModel` (OBBRSS) of its triangles (trimesh
loads the .obj, robot.mesh_cache keeps its arrays; the URDF mesh origin is applied); obstacles are `fcl.Box` / `fcl.Cylinder`
(cylinder axis = local z, as in the dataset contract). Links and obstacles live in two dynamic
AABB-tree broad-phase managers; a configuration moves the link objects and collides the managers
(environment) or walks the non-ignored link pairs (self collision).

In collision if: FCL reports an intersection (contact) between a link's triangles and an obstacle,
or between the triangles of two links not in :data:`SELF_COLLISION_IGNORE`. FCL tests triangle
surfaces against solid primitives, so an obstacle entirely inside a link's (closed) mesh is missed;
obstacles of the scene generators are far larger than that.

This is the slow oracle of the ensemble: a Python loop over configurations.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from robot.collision.pybullet_checker import SELF_COLLISION_IGNORE
from robot.constants import FINGER_WIDTH
from robot.kinematics import LINK_NAMES, as_batch, check_finger_width, fk
from robot.primitives import Obstacles

__all__ = ["FclChecker", "SELF_COLLISION_IGNORE", "link_meshes"]


@lru_cache(maxsize=1)
def link_meshes() -> tuple[tuple[str, np.ndarray, np.ndarray], ...]:
    """(link name, vertices (V, 3), faces (F, 3)) of every collision mesh, in the link frame
    (trimesh's arrays, through robot.mesh_cache: a process pays no trimesh import once cached)."""
    from robot import urdf
    from robot.mesh_cache import collision_mesh

    out = []
    for m in urdf.meshes("collision"):
        v, f = collision_mesh(m.filename, m.origin)
        v.flags.writeable = False
        f.flags.writeable = False
        out.append((m.link, v, f))
    return tuple(out)


def _bvh(vertices: np.ndarray, faces: np.ndarray):
    import fcl

    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(vertices, faces)
    model.endModel()
    return model


@lru_cache(maxsize=4)
def _robot_objects(self_collision_ignore: frozenset):
    """The robot side of an FclChecker, for link pairs outside `self_collision_ignore`: ((LINK_NAMES
    index, CollisionObject) per link mesh, their DynamicAABBTreeCollisionManager, the self-tested
    CollisionObject pairs, their link-name pairs). Shared by the checkers of one process (their
    queries set every link's transform first; single-threaded use)."""
    import fcl

    links = []
    for link, v, f in link_meshes():
        links.append((LINK_NAMES.index(link), fcl.CollisionObject(_bvh(v, f), fcl.Transform())))
    manager = fcl.DynamicAABBTreeCollisionManager()
    manager.registerObjects([o for _, o in links])
    manager.setup()
    # (the manager's self-collide callback hands back fresh wrappers that cannot be told apart,
    # so self collision walks the listed pairs directly)
    names = [LINK_NAMES[i] for i, _ in links]
    pairs = [
        (i, j) for i in range(len(names)) for j in range(i + 1, len(names))
        if frozenset((names[i], names[j])) not in self_collision_ignore
    ]
    return (tuple(links), manager, tuple((links[i][1], links[j][1]) for i, j in pairs),
            tuple((names[i], names[j]) for i, j in pairs))


def _transform(t: np.ndarray):
    import fcl

    return fcl.Transform(np.ascontiguousarray(t[:3, :3]), np.ascontiguousarray(t[:3, 3]))


class FclChecker:
    """Environment and self collision of the Panda's collision meshes with python-fcl.

    Args:
        obstacles: the scene (base frame).
        self_collision_ignore: link pairs never checked for self collision.
        finger_width: opening of each finger [m] (the finger links' FK), in
            robot.kinematics.FINGER_WIDTH_RANGE.
    """

    def __init__(self, obstacles: Obstacles | None = None,
                 self_collision_ignore: frozenset = SELF_COLLISION_IGNORE, *,
                 finger_width: float = FINGER_WIDTH):
        import fcl

        self.finger_width = check_finger_width(finger_width)
        self._fcl = fcl
        # the link objects, their manager and the self pairs, built once per process: every query
        # places the links first, so checkers of several scenes share them (~35 ms per scene saved)
        self._links, self._robot, self._self_pairs, self._self_pair_names = _robot_objects(frozenset(self_collision_ignore))
        self._env = None
        self.obstacles = Obstacles()
        self.set_obstacles(obstacles if obstacles is not None else Obstacles())

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """Replace the obstacle set."""
        fcl = self._fcl
        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be robot.primitives.Obstacles, got {type(obstacles).__name__}")
        self.obstacles = obstacles
        objs = []
        for c, d, r in zip(obstacles.cuboid_centers, obstacles.cuboid_dims, obstacles.cuboid_rotations):
            objs.append(fcl.CollisionObject(fcl.Box(*map(float, d)), fcl.Transform(r, c)))
        for c, rad, h, r in zip(obstacles.cylinder_centers, obstacles.cylinder_radii,
                                obstacles.cylinder_heights, obstacles.cylinder_rotations):
            objs.append(fcl.CollisionObject(fcl.Cylinder(float(rad), float(h)), fcl.Transform(r, c)))
        self._obstacle_objects = objs  # keep the Python objects alive
        if objs:
            env = fcl.DynamicAABBTreeCollisionManager()
            env.registerObjects(objs)
            env.setup()
            self._env = env
        else:
            self._env = None

    def _place(self, frames: np.ndarray) -> None:
        """Move the link objects to T_link_in_base frames (L, 4, 4)."""
        for idx, obj in self._links:
            obj.setTransform(_transform(frames[idx]))
        self._robot.update()

    def _env_one(self) -> bool:
        data = self._fcl.CollisionData()
        self._robot.collide(self._env, data, self._fcl.defaultCollisionCallback)
        return bool(data.result.is_collision)

    def _self_one(self) -> bool:
        fcl = self._fcl
        req = fcl.CollisionRequest()
        for a, b in self._self_pairs:
            if fcl.collide(a, b, req, fcl.CollisionResult()) > 0:
                return True
        return False

    def env_contacts(self, q: np.ndarray) -> list[tuple[str, int]]:
        """(link name, obstacle index: cuboids first, then cylinders) of every intersecting pair at one
        configuration q (7,) [rad]; empty when free."""
        fcl = self._fcl
        qb, _ = as_batch(q)
        self._place(fk(qb[:1], self.finger_width)[0])
        req = fcl.CollisionRequest()
        return [
            (LINK_NAMES[idx], k)
            for idx, link in self._links
            for k, obj in enumerate(self._obstacle_objects)
            if fcl.collide(link, obj, req, fcl.CollisionResult()) > 0
        ]

    def self_contacts(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Intersecting link pairs (not ignored) at one configuration q (7,) [rad]."""
        fcl = self._fcl
        qb, _ = as_batch(q)
        self._place(fk(qb[:1], self.finger_width)[0])
        req = fcl.CollisionRequest()
        return [n for (a, b), n in zip(self._self_pairs, self._self_pair_names)
                if fcl.collide(a, b, req, fcl.CollisionResult()) > 0]

    def env_collision(self, q: np.ndarray) -> np.ndarray:
        """Robot-obstacle intersection per configuration: q (B, 7) [rad] -> bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        if self._env is not None:
            frames = fk(qb, self.finger_width)
            for i in range(len(qb)):
                self._place(frames[i])
                out[i] = self._env_one()
        return out[0] if single else out

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        """Link-link intersection (pairs not ignored): q (B, 7) -> bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        frames = fk(qb, self.finger_width)
        for i in range(len(qb)):
            self._place(frames[i])
            out[i] = self._self_one()
        return out[0] if single else out

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """env or self collision, bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        frames = fk(qb, self.finger_width)
        for i in range(len(qb)):
            self._place(frames[i])
            out[i] = (self._env is not None and self._env_one()) or self._self_one()
        return out[0] if single else out
