"""Forward kinematics against pybullet's link states, torch FK against numpy, Jacobians against
finite differences."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
import torch

from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG, REAL_JOINT_LIMITS, urdf_path
from robot.kinematics import (
    EEF_INDEX,
    LINK_NAMES,
    eef_jacobian,
    eef_jacobian_of,
    eef_pose,
    fk,
    fk_torch,
    link_index,
    point_jacobian,
)
from robot.transforms import matrix_to_quat, quat_to_matrix, rotation_angle


def _random_q(rng, n):
    return rng.uniform(REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1], size=(n, 7))


@pytest.fixture(scope="module")
def bullet():
    cid = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=cid)
    names = {pb.getJointInfo(body, i, physicsClientId=cid)[12].decode(): i for i in range(pb.getNumJoints(body, physicsClientId=cid))}
    yield cid, body, names
    pb.disconnect(cid)


def test_fk_matches_pybullet_on_10000_configurations(bullet):
    cid, body, names = bullet
    rng = np.random.default_rng(7)
    q = _random_q(rng, 10_000)
    frames = fk(q)
    links = [n for n in LINK_NAMES[1:-1]]
    idx = [names[n] for n in links]
    pos_err = rot_err = 0.0
    for k in range(len(q)):
        for j in range(7):
            pb.resetJointState(body, j, q[k, j], physicsClientId=cid)
        pb.resetJointState(body, names["panda_leftfinger"], FINGER_WIDTH, physicsClientId=cid)
        pb.resetJointState(body, names["panda_rightfinger"], FINGER_WIDTH, physicsClientId=cid)
        states = pb.getLinkStates(body, idx, computeForwardKinematics=True, physicsClientId=cid)
        pos = np.array([s[4] for s in states])
        quat = np.array([s[5] for s in states])[:, [3, 0, 1, 2]]
        ours = frames[k, 1:-1]
        pos_err = max(pos_err, np.abs(ours[:, :3, 3] - pos).max())
        rot_err = max(rot_err, rotation_angle(ours[:, :3, :3], quat_to_matrix(quat)).max())
    assert pos_err < 1e-6, pos_err
    assert rot_err < 1e-6, rot_err


def test_fk_rotation_matrices_match_pybullet_elementwise(bullet):
    cid, body, names = bullet
    rng = np.random.default_rng(3)
    q = _random_q(rng, 500)
    frames = fk(q)
    idx = [names[n] for n in LINK_NAMES[1:-1]]
    worst = 0.0
    for k in range(len(q)):
        for j in range(7):
            pb.resetJointState(body, j, q[k, j], physicsClientId=cid)
        pb.resetJointState(body, names["panda_leftfinger"], FINGER_WIDTH, physicsClientId=cid)
        pb.resetJointState(body, names["panda_rightfinger"], FINGER_WIDTH, physicsClientId=cid)
        states = pb.getLinkStates(body, idx, computeForwardKinematics=True, physicsClientId=cid)
        rot = quat_to_matrix(np.array([s[5] for s in states])[:, [3, 0, 1, 2]])
        worst = max(worst, np.abs(frames[k, 1:-1, :3, :3] - rot).max())
    assert worst < 1e-6, worst


def test_right_gripper_is_link8_offset_and_yaw():
    q = NEUTRAL_CONFIG
    frames = fk(q)
    t8 = frames[link_index("panda_link8")]
    tg = frames[EEF_INDEX]
    local = np.linalg.inv(t8) @ tg
    assert np.allclose(local[:3, 3], [0, 0, 0.1], atol=1e-12)
    assert np.isclose(np.arctan2(local[1, 0], local[0, 0]), 3 * np.pi / 4, atol=1e-12)


def test_torch_fk_matches_numpy_and_is_differentiable():
    rng = np.random.default_rng(1)
    q = _random_q(rng, 256)
    qt = torch.tensor(q, requires_grad=True)
    frames_t = fk_torch(qt)
    assert np.abs(frames_t.detach().numpy() - fk(q)).max() < 1e-12
    frames_t[:, EEF_INDEX, :3, 3].sum().backward()
    jac = eef_jacobian(q)
    assert np.allclose(qt.grad.numpy(), jac[:, :3].sum(axis=1), atol=1e-9)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    q = _random_q(rng, 20)
    jac = eef_jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        tp, tm = eef_pose(q + dq), eef_pose(q - dq)
        dp = (tp[:, :3, 3] - tm[:, :3, 3]) / (2 * eps)
        assert np.allclose(jac[:, :3, i], dp, atol=1e-7)
        # angular velocity from dR Rᵀ
        dr = (tp[:, :3, :3] - tm[:, :3, :3]) / (2 * eps)
        w = np.einsum("bij,bkj->bik", dr, eef_pose(q)[:, :3, :3])
        omega = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], -1)
        assert np.allclose(jac[:, 3:, i], omega, atol=1e-6)


def test_jacobian_and_pose_from_one_fk_are_those_of_their_own():
    """newton_refine takes the pose and the Jacobian from one FK: bit for bit what eef_pose and
    eef_jacobian give."""
    q = _random_q(np.random.default_rng(5), 16)
    frames = fk(q)
    assert np.array_equal(eef_jacobian_of(frames), eef_jacobian(q))
    assert np.array_equal(frames[:, EEF_INDEX], eef_pose(q))


def test_point_jacobian_of_points_on_link5():
    rng = np.random.default_rng(4)
    q = _random_q(rng, 5)
    k = link_index("panda_link5")
    local = np.array([0.03, -0.02, 0.05, 1.0])
    frames = fk(q)
    p = (frames[:, k] @ local)[:, None, :3]
    jac = point_jacobian(frames, k, p)[:, 0]
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        dp = ((fk(q + dq)[:, k] @ local)[:, :3] - (fk(q - dq)[:, k] @ local)[:, :3]) / (2 * eps)
        assert np.allclose(jac[:, :, i], dp, atol=1e-7)
    assert np.all(jac[:, :, 5:] == 0)  # joints 6 and 7 do not move link 5


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros(6), "shape"),
        (np.zeros((3, 8)), "shape"),
        (np.full(7, np.nan), "NaN"),
    ],
)
def test_bad_configurations_raise(bad, message):
    with pytest.raises(ValueError, match=message):
        fk(bad)


def test_unknown_link_lists_valid_names():
    with pytest.raises(ValueError, match="panda_link0"):
        link_index("panda_link9")


def test_quaternion_round_trip():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(1000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    assert np.allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-12)
