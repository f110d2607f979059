"""PybulletChecker moves the shared robot's seven arm joints in one resetJointStatesMultiDof call:
the same joint positions and link poses, bit for bit, as one resetJointState per joint."""

from __future__ import annotations

import numpy as np
import pybullet as p

from robot.collision.pybullet_checker import PybulletChecker
from robot.constants import REAL_JOINT_LIMITS
from robot.primitives import Cuboid, Obstacles


def test_multi_joint_set_matches_one_call_per_joint():
    checker = PybulletChecker(Obstacles.from_primitives([Cuboid([0.5, 0.0, 0.3], [0.2, 0.6, 0.05])]))
    c = checker._c
    rng = np.random.default_rng(5)
    for q in rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], (40, 7)):
        checker._set(q)
        fast = [p.getLinkState(c.robot, j, computeForwardKinematics=True, physicsClientId=c.client)[4:6]
                for j in c.arm_joints]
        for j, v in zip(c.arm_joints, q):
            p.resetJointState(c.robot, j, float(v), physicsClientId=c.client)
        slow = [p.getLinkState(c.robot, j, computeForwardKinematics=True, physicsClientId=c.client)[4:6]
                for j in c.arm_joints]
        assert fast == slow
        assert [p.getJointState(c.robot, j, physicsClientId=c.client)[0] for j in c.arm_joints] == q.tolist()


def test_the_robot_is_loaded_without_visual_shapes_and_measures_the_same():
    """The checker's client loads collision shapes only (URDF_IGNORE_VISUAL_SHAPES, ≈ 0.2 CPU-s a
    process; pybullet then shows the collision meshes): no visual mesh is parsed, and the
    closest-point distances are those of a robot loaded with its visual meshes, bit for bit."""
    from robot.constants import urdf_path

    checker = PybulletChecker(Obstacles.from_primitives([Cuboid([0.5, 0.0, 0.3], [0.2, 0.6, 0.05])]))
    c = checker._c
    shown = [row[4].decode() for row in p.getVisualShapeData(c.robot, physicsClientId=c.client)]
    assert shown and all("/collision/" in f for f in shown)
    full = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf_path()), basePosition=[0, 0, 0], useFixedBase=True, physicsClientId=full)
        assert any("/visual/" in row[4].decode() for row in p.getVisualShapeData(robot, physicsClientId=full))
        rng = np.random.default_rng(9)
        pairs = [(a, b) for a in c.collision_links for b in c.collision_links if a < b][::3]
        for q in rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], (25, 7)):
            checker._set(q)
            for j, v in zip(c.arm_joints, q):
                p.resetJointState(robot, j, float(v), physicsClientId=full)
            for j in c.finger_joints:
                p.resetJointState(robot, j, p.getJointState(c.robot, j, physicsClientId=c.client)[0],
                                  physicsClientId=full)
            for a, b in pairs:
                mine = [pt[8] for pt in p.getClosestPoints(c.robot, c.robot, 0.3, linkIndexA=a, linkIndexB=b,
                                                             physicsClientId=c.client)]
                theirs = [pt[8] for pt in p.getClosestPoints(robot, robot, 0.3, linkIndexA=a, linkIndexB=b,
                                                               physicsClientId=full)]
                assert mine == theirs
    finally:
        p.disconnect(full)
