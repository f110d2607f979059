"""Link pairs that self-collision checks skip, in one place for every checker.

The mesh checkers (pybullet, FCL) skip links joined by a joint (link7–link8–hand counts as one joint;
link8 carries no geometry), the gripper's own parts, and link7–hand as in the reference (its
"link6–link8" in pybullet's 0-based link indices). The sphere model skips more: spheres are fatter than
the meshes, so pairs that sit close by construction would be flagged in most configurations.
"""

from __future__ import annotations

__all__ = ["MESH_SELF_COLLISION_IGNORE", "SPHERE_SELF_COLLISION_IGNORE"]


def _pairs(*pairs: tuple[str, str]) -> frozenset[frozenset[str]]:
    return frozenset(frozenset(p) for p in pairs)


#: Pairs the mesh checkers (pybullet, FCL) never test.
MESH_SELF_COLLISION_IGNORE: frozenset[frozenset[str]] = _pairs(
    ("panda_link0", "panda_link1"),
    ("panda_link1", "panda_link2"),
    ("panda_link2", "panda_link3"),
    ("panda_link3", "panda_link4"),
    ("panda_link4", "panda_link5"),
    ("panda_link5", "panda_link6"),
    ("panda_link6", "panda_link7"),
    ("panda_link7", "panda_link8"),
    ("panda_link8", "panda_hand"),
    ("panda_link7", "panda_hand"),
    ("panda_hand", "panda_leftfinger"),
    ("panda_hand", "panda_rightfinger"),
    ("panda_leftfinger", "panda_rightfinger"),
)

#: Pairs the sphere model never tests: the mesh pairs plus those below. Because of the extra pairs the
#: sphere self check is a fast filter, not the answer of record (experts.verify screens with a sphere
#: checker built on MESH_SELF_COLLISION_IGNORE, which is exact).
SPHERE_SELF_COLLISION_IGNORE: frozenset[frozenset[str]] = MESH_SELF_COLLISION_IGNORE | _pairs(
    ("panda_link7", "panda_leftfinger"),
    ("panda_link7", "panda_rightfinger"),
    # link6 - link8 (the hand and fingers) as in the reference
    ("panda_link6", "panda_hand"),
    ("panda_link6", "panda_leftfinger"),
    ("panda_link6", "panda_rightfinger"),
    # link5 - link7 (across the short link6): their spheres overlap at the neutral config and in
    # ~60 % of random configurations, the meshes in ~7 %. The mesh checkers do test this pair.
    ("panda_link5", "panda_link7"),
)
