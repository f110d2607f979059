"""The written-down interfaces hold for the classes that claim them (structural checks)."""

from __future__ import annotations

import numpy as np

from experts.protocols import Expert, ExpertConfig
from experts.registry import config_class, expert_class, expert_names
from robot.collision.fcl_checker import FclChecker
from robot.collision.protocols import CollisionChecker
from robot.collision.pybullet_checker import PybulletChecker
from robot.collision.spheres import SphereChecker
from robot.constants import NEUTRAL_CONFIG
from robot.primitives import Cuboid, Obstacles


def test_every_registered_expert_and_config_satisfies_the_protocols():
    for name in expert_names():
        assert issubclass(expert_class(name), Expert), name
        assert isinstance(config_class(name)(), ExpertConfig), name


def test_checkers_satisfy_the_protocol_and_agree_on_a_clear_scene():
    far = Obstacles.from_primitives([Cuboid(center=np.array([3.0, 3.0, 3.0]), dims=np.array([0.1, 0.1, 0.1]))])
    near = Obstacles.from_primitives([Cuboid(center=np.array([0.0, 0.0, 0.5]), dims=np.array([0.4, 0.4, 0.4]))])
    q = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)[None]
    for cls in (SphereChecker, PybulletChecker, FclChecker):
        checker = cls(far)
        assert isinstance(checker, CollisionChecker), cls.__name__
        assert not checker.in_collision(q)[0], cls.__name__
        assert cls(near).env_collision(q)[0], cls.__name__  # a box around the arm collides
