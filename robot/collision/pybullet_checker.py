"""Mesh collision checks with pybullet (the URDF's collision meshes, as pybullet's convex hulls).

One DIRECT client per process, created on first use by :func:`shared_client` and reused; the Panda
is loaded into it once (fixed base at the origin, fingers at FINGER_WIDTH). A checker owns its
finger opening (``finger_width``, m per finger): before each query it moves the shared robot's
finger joints there if another checker left them elsewhere. A checker owns its obstacle bodies (compounds of up to 16 boxes and cylinders each) that `set_obstacles` replaces
without touching the client, so many checkers can live in one process.

In collision if: the collision geometry penetrates, i.e. pybullet's closest points between the
robot's links and an obstacle (or between two links not in :data:`SELF_COLLISION_IGNORE`) include a
distance below minus the margins pybullet wraps around the meshes. pybullet's URDF loader gives
every convex mesh a collision margin of :data:`MESH_MARGIN` (1 mm) that its distances include
(measured: link-link distances are 2 mm below FCL's, link-box distances 1 mm below); boxes and
cylinders carry their margin inside their extents. Subtracting it makes pybullet answer for the
true mesh surfaces, as FCL does: env collision if d < −MESH_MARGIN, self collision if
d < −2·MESH_MARGIN. Touching is free.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot.collision.pairs import MESH_SELF_COLLISION_IGNORE
from robot.collision.row_memo import RowMemo
from robot.constants import FINGER_WIDTH, urdf_path
from robot.kinematics import as_batch, check_finger_width
from robot.primitives import Obstacles

__all__ = ["PybulletChecker", "shared_client", "SELF_COLLISION_IGNORE", "MESH_MARGIN", "MAX_COMPOUND_SHAPES",
           "obstacle_label"]

#: pybullet keeps at most 16 children in a compound shape (createCollisionShapeArray silently drops
#: the rest), so the obstacles are split into bodies of at most this many shapes.
MAX_COMPOUND_SHAPES = 16

#: Collision margin [m] pybullet's URDF loader puts around each convex mesh (its distances include it).
MESH_MARGIN = 0.001

#: Link pairs not checked for self collision (see robot.collision.pairs).
SELF_COLLISION_IGNORE = MESH_SELF_COLLISION_IGNORE


def obstacle_label(obstacles: Obstacles, index: int) -> str:
    """Name of obstacle `index` (cuboids first, then cylinders) as a problem file spells it: ``cuboids[i]``
    or ``cylinders[j]``."""
    c = obstacles.num_cuboids
    return f"cuboids[{index}]" if index < c else f"cylinders[{index - c}]"


@dataclass(frozen=True)
class _Client:
    """The process's pybullet DIRECT client with the Panda loaded."""

    pid: int
    client: int
    robot: int
    arm_joints: tuple[int, ...]  # pybullet joint indices of panda_joint1..7
    link_index: dict  # link name -> pybullet link index (-1 = base, panda_link0)
    collision_links: tuple[int, ...]  # pybullet link indices that have collision geometry
    finger_joints: tuple[int, ...]  # pybullet joint indices of the two prismatic finger joints
    finger_at: list  # [current finger joint position [m]] of the shared robot (mutable, one entry)

    @property
    def arm_joint_list(self) -> list[int]:
        """arm_joints as the list pybullet's multi-joint calls take."""
        return list(self.arm_joints)


@lru_cache(maxsize=None)
def _client_for(pid: int) -> _Client:
    import pybullet as p

    cid = p.connect(p.DIRECT)
    # collision shapes only: the visual meshes are never drawn from this client (robot.render loads
    # its own), and parsing them was ≈ 0.2 of the 0.28 CPU-s a process paid for the robot
    robot = p.loadURDF(str(urdf_path()), basePosition=[0, 0, 0], useFixedBase=True,
                       flags=p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=cid)
    link_index = {p.getBodyInfo(robot, physicsClientId=cid)[0].decode(): -1}
    arm, fingers = [], []
    for j in range(p.getNumJoints(robot, physicsClientId=cid)):
        info = p.getJointInfo(robot, j, physicsClientId=cid)
        name, link = info[1].decode(), info[12].decode()
        link_index[link] = j
        if name.startswith("panda_joint") and info[2] == p.JOINT_REVOLUTE:
            arm.append((int(name.removeprefix("panda_joint")), j))
        elif info[2] == p.JOINT_PRISMATIC:
            fingers.append(j)
    arm_joints = tuple(j for _, j in sorted(arm))
    if len(arm_joints) != 7:
        raise RuntimeError(f"Internal error: expected 7 revolute arm joints in the URDF, found {len(arm_joints)}")
    for j in fingers:
        p.resetJointState(robot, j, FINGER_WIDTH, physicsClientId=cid)
    with_geometry = tuple(
        idx for idx in sorted(link_index.values())
        if p.getCollisionShapeData(robot, idx, physicsClientId=cid)
    )
    return _Client(pid, cid, robot, arm_joints, link_index, with_geometry, tuple(fingers), [FINGER_WIDTH])


def shared_client() -> _Client:
    """This process's pybullet client (created on first call; a forked child gets its own)."""
    return _client_for(os.getpid())


class PybulletChecker:
    """Environment and self collision of the Panda's collision meshes in pybullet.

    Args:
        obstacles: the scene (base frame); None = no obstacles until :meth:`set_obstacles`.
        self_collision_ignore: link pairs never checked for self collision.
        finger_width: opening of each finger [m], in robot.kinematics.FINGER_WIDTH_RANGE.
    """

    def __init__(self, obstacles: Obstacles | None = None,
                 self_collision_ignore: frozenset = SELF_COLLISION_IGNORE, *,
                 finger_width: float = FINGER_WIDTH):
        self.finger_width = check_finger_width(finger_width)
        self._c = shared_client()
        self._bodies: list[int] = []
        # rows of link_distances / self_pair_distances by (kind, max_distance) and configuration:
        # pybullet's answer depends only on these (and the obstacles, which clear it)
        self._rows = RowMemo(limit=50_000)
        self.obstacles = Obstacles()
        names = {v: k for k, v in self._c.link_index.items()}
        links = self._c.collision_links
        self._self_pairs = tuple(
            (a, b)
            for i, a in enumerate(links)
            for b in links[i + 1 :]
            if frozenset((names[a], names[b])) not in self_collision_ignore
        )
        from robot.kinematics import LINK_NAMES

        # pybullet link index -> column of link_distances, and the LINK_NAMES row of each column
        self._link_column = {pb: i for i, pb in enumerate(links)}
        self.collision_link_rows = np.array([LINK_NAMES.index(names[pb]) for pb in links], dtype=np.int64)
        # (P, 2) LINK_NAMES rows of the self-tested link pairs, in the columns of self_pair_distances
        self.self_pair_rows = np.array([(LINK_NAMES.index(names[a]), LINK_NAMES.index(names[b]))
                                        for a, b in self._self_pairs], dtype=np.int64).reshape(-1, 2)
        if obstacles is not None:
            self.set_obstacles(obstacles)

    @property
    def client(self) -> int:
        return self._c.client

    @property
    def robot(self) -> int:
        return self._c.robot

    def set_obstacles(self, obstacles: Obstacles) -> None:
        """Replace this checker's obstacle body (the client and robot stay)."""
        import pybullet as p

        if not isinstance(obstacles, Obstacles):
            raise TypeError(f"obstacles must be robot.primitives.Obstacles, got {type(obstacles).__name__}")
        self._remove_body()
        self._rows.clear()
        self.obstacles = obstacles
        if len(obstacles) == 0:
            return
        types, half, radii, lengths, pos, orn = [], [], [], [], [], []
        for c, d, q in zip(obstacles.cuboid_centers, obstacles.cuboid_dims, obstacles.cuboid_quats):
            types.append(p.GEOM_BOX)
            half.append((d / 2).tolist())
            radii.append(0.0)
            lengths.append(0.0)
            pos.append(c.tolist())
            orn.append([q[1], q[2], q[3], q[0]])
        for c, r, h, q in zip(obstacles.cylinder_centers, obstacles.cylinder_radii,
                              obstacles.cylinder_heights, obstacles.cylinder_quats):
            types.append(p.GEOM_CYLINDER)
            half.append([0.0, 0.0, 0.0])
            radii.append(float(r))
            lengths.append(float(h))
            pos.append(c.tolist())
            orn.append([q[1], q[2], q[3], q[0]])
        for start in range(0, len(types), MAX_COMPOUND_SHAPES):
            part = slice(start, start + MAX_COMPOUND_SHAPES)
            shape = p.createCollisionShapeArray(
                shapeTypes=types[part], halfExtents=half[part], radii=radii[part], lengths=lengths[part],
                collisionFramePositions=pos[part], collisionFrameOrientations=orn[part], physicsClientId=self.client,
            )
            if shape < 0:  # pragma: no cover - pybullet refused the shape
                raise RuntimeError("Internal error: pybullet could not create the obstacle shapes")
            self._bodies.append(
                p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=self.client)
            )
        got = sum(len(p.getCollisionShapeData(b, -1, physicsClientId=self.client)) for b in self._bodies)
        if got != len(types):  # pragma: no cover - guards the compound-size limit
            raise RuntimeError(f"Internal error: pybullet holds {got} of {len(types)} obstacle shapes")

    def _remove_body(self) -> None:
        import pybullet as p

        for body in self._bodies:
            try:
                p.removeBody(body, physicsClientId=self.client)
            except p.error:  # pragma: no cover - client already gone at interpreter exit
                pass
        self._bodies = []

    def close(self) -> None:
        """Remove this checker's obstacle body from the shared client."""
        self._remove_body()

    def __del__(self):
        try:
            self._remove_body()
        except Exception:  # pragma: no cover - interpreter teardown
            pass

    def _set(self, q: np.ndarray) -> None:
        import pybullet as p

        c = self._c
        if c.finger_at[0] != self.finger_width:
            for j in c.finger_joints:
                p.resetJointState(c.robot, j, self.finger_width, physicsClientId=c.client)
            c.finger_at[0] = self.finger_width
        # one call for the seven arm joints (the same state as seven resetJointState calls, each of
        # which costs about as much as the whole batch)
        p.resetJointStatesMultiDof(c.robot, c.arm_joint_list, [[v] for v in q.tolist()], physicsClientId=c.client)

    def _env_one(self) -> bool:
        import pybullet as p

        robot, client, closest = self._c.robot, self._c.client, p.getClosestPoints
        for body in self._bodies:
            pts = closest(robot, body, 0.0, physicsClientId=client)
            if any(pt[8] < -MESH_MARGIN for pt in pts):
                return True
        return False

    def _self_one(self) -> bool:
        import pybullet as p

        robot, client, closest = self._c.robot, self._c.client, p.getClosestPoints
        for a, b in self._self_pairs:
            pts = closest(robot, robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=client)
            if any(pt[8] < -2 * MESH_MARGIN for pt in pts):
                return True
        return False

    def env_contacts(self, q: np.ndarray) -> list[tuple[str, int, float]]:
        """Who penetrates whom at one configuration q (7,) [rad]: (link name, obstacle index (cuboids
        first, then cylinders; see :func:`obstacle_label`), penetration depth [m] > 0), deepest first,
        one entry per (link, obstacle). Empty when free. pybullet reports the compound body, so the
        obstacle is the one whose surface is nearest the contact point on the obstacle side."""
        import pybullet as p

        qb, _ = as_batch(q)
        self._set(qb[0])
        prims = self.obstacles.primitives()
        names = {v: k for k, v in self._c.link_index.items()}
        deepest: dict[tuple[str, int], float] = {}
        for b, body in enumerate(self._bodies):
            part = range(b * MAX_COMPOUND_SHAPES, min((b + 1) * MAX_COMPOUND_SHAPES, len(prims)))
            for pt in p.getClosestPoints(self.robot, body, 0.0, physicsClientId=self.client):
                if pt[8] >= -MESH_MARGIN:
                    continue
                on_obstacle = np.asarray(pt[6], dtype=np.float64)[None]
                nearest = min(part, key=lambda i: abs(float(prims[i].sdf(on_obstacle)[0])))
                key = (names[pt[3]], nearest)
                deepest[key] = max(deepest.get(key, 0.0), -(pt[8] + MESH_MARGIN))
        return sorted(((k[0], k[1], d) for k, d in deepest.items()), key=lambda t: -t[2])

    def self_contacts(self, q: np.ndarray) -> list[tuple[str, str]]:
        """Link pairs (not ignored) that penetrate each other at one configuration q (7,) [rad]."""
        import pybullet as p

        qb, _ = as_batch(q)
        self._set(qb[0])
        names = {v: k for k, v in self._c.link_index.items()}
        out = []
        for a, b in self._self_pairs:
            pts = p.getClosestPoints(self.robot, self.robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=self.client)
            if any(pt[8] < -2 * MESH_MARGIN for pt in pts):
                out.append((names[a], names[b]))
        return out

    def env_collision(self, q: np.ndarray) -> np.ndarray:
        """Robot-obstacle penetration per configuration: q (B, 7) [rad] -> bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        if bool(self._bodies):
            for i, qi in enumerate(qb):
                self._set(qi)
                out[i] = self._env_one()
        return out[0] if single else out

    def self_collision(self, q: np.ndarray) -> np.ndarray:
        """Link-link penetration (pairs not ignored): q (B, 7) -> bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        for i, qi in enumerate(qb):
            self._set(qi)
            out[i] = self._self_one()
        return out[0] if single else out

    def in_collision(self, q: np.ndarray) -> np.ndarray:
        """env or self collision, bool (B,)."""
        qb, single = as_batch(q)
        out = np.zeros(len(qb), dtype=bool)
        for i, qi in enumerate(qb):
            self._set(qi)
            out[i] = (bool(self._bodies) and self._env_one()) or self._self_one()
        return out[0] if single else out

    def min_distance(self, q: np.ndarray, max_distance: float = 1.0) -> np.ndarray:
        """Smallest robot-obstacle distance [m] of the meshes (negative = penetration), capped at max_distance.

        pybullet's mesh margin is added back, so this is the distance between the true surfaces.
        """
        import pybullet as p

        qb, single = as_batch(q)
        out = np.full(len(qb), float(max_distance))
        if bool(self._bodies):
            for i, qi in enumerate(qb):
                self._set(qi)
                pts = [
                    pt
                    for body in self._bodies
                    for pt in p.getClosestPoints(self.robot, body, max_distance, physicsClientId=self.client)
                ]
                if pts:
                    out[i] = min(min(pt[8] for pt in pts) + MESH_MARGIN, max_distance)
        return out[0] if single else out

    def link_distances(self, q: np.ndarray, max_distance: float = 0.2) -> np.ndarray:
        """Per link with geometry, the hull-obstacle distance [m] (negative = penetration), (B, L).

        Columns follow :attr:`collision_link_rows` (LINK_NAMES indices). pybullet's mesh margin is
        added back (true hull surfaces); a link with nothing within `max_distance` reads max_distance.
        """
        import pybullet as p

        qb, _ = as_batch(q)
        out = np.full((len(qb), len(self.collision_link_rows)), float(max_distance))
        if bool(self._bodies):
            col = self._link_column
            robot, client, closest = self._c.robot, self._c.client, p.getClosestPoints
            for i, key in self._rows.fill(qb, out, ("link", float(max_distance))):
                self._set(qb[i])
                row = out[i]
                for body in self._bodies:
                    for pt in closest(robot, body, max_distance, physicsClientId=client):
                        c = col[pt[3]]
                        d = pt[8] + MESH_MARGIN
                        if d < row[c]:
                            row[c] = d
                self._rows.put(key, row)
        return out

    def self_pair_distances(self, q: np.ndarray, max_distance: float = 0.2,
                            columns: np.ndarray | None = None) -> np.ndarray:
        """Per self-tested link pair, the hull-hull distance [m] (negative = penetration), (B, P).

        Columns follow :attr:`self_pair_rows` (`columns`: only those pairs, indices into it, in that
        order; the values are the full query's). Both hulls' mesh margins are added back (true hull
        surfaces: ``self_collision`` flags a pair exactly where this is < 0); a pair with nothing
        within `max_distance` reads max_distance.
        """
        import pybullet as p

        qb, _ = as_batch(q)
        everything = columns is None
        cols = range(len(self._self_pairs)) if everything else [int(c) for c in np.asarray(columns).reshape(-1)]
        out = np.full((len(qb), len(cols)), float(max_distance))
        robot, client, closest, pairs = self._c.robot, self._c.client, p.getClosestPoints, self._self_pairs
        full_tag = ("self", float(max_distance))
        for i, key in self._rows.fill(qb, out, full_tag if everything else (*full_tag, tuple(cols))):
            if not everything:
                known = self._rows.get((full_tag, key[1]))  # the configuration's full row, if asked before
                if known is not None:
                    out[i] = known[cols]
                    continue
            self._set(qb[i])
            row = out[i]
            for k, c in enumerate(cols):
                a, b = pairs[c]
                pts = closest(robot, robot, max_distance, linkIndexA=a, linkIndexB=b, physicsClientId=client)
                if pts:
                    row[k] = min(min(pt[8] for pt in pts) + 2 * MESH_MARGIN, max_distance)
            self._rows.put(key, row)
        return out
