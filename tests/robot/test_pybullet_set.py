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
