"""Collision checkers of the Panda against a scene of cuboids and cylinders.

- :mod:`robot.collision.spheres`: the fitted sphere model, fast and conservative (numba).
- :mod:`robot.collision.pybullet_checker`: pybullet's mesh collision (one DIRECT client per process).
- :mod:`robot.collision.fcl_checker`: python-fcl BVH meshes.
- :mod:`robot.collision.ensemble`: both mesh checkers (and an optional sphere pre-screen).

Semantics are documented in docs/collision.md. Submodules import their dependencies lazily.
"""

__all__ = ["spheres", "pybullet_checker", "fcl_checker", "ensemble"]
