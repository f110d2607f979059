"""The Global expert's planning checks with the fingers open (issue 13): 10 mm of mesh clearance at
finger-only contacts away from a solve's endpoints (configurations 3° apart let a finger pad move
centimetres between checks), 2 mm at the endpoints, tapered within _Scene.ENDPOINT_RADIUS_RAD (0.2 rad) of them; unchanged at 0.025."""

from __future__ import annotations

import numpy as np

from experts.global_expert.expert import GlobalExpert, _Scene
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import fk, link_index
from robot.primitives import Cuboid, Obstacles
from robot.transforms import matrix_to_quat

Q = np.asarray(NEUTRAL_CONFIG)


def plate_5mm_outside_open_finger() -> Obstacles:
    """A 2 × 0.2 × 2 cm plate 7.1 cm along the hand's +y at the pads' height: at 0.04 only the left
    finger's spheres touch it, its mesh is 5.5 mm away; far from the 0.025 finger."""
    t_hand = fk(Q)[link_index("panda_hand")]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.071, 0.09]) + t_hand[:3, 3]
    return Obstacles.from_primitives(
        [Cuboid(center=centre, dims=np.array([0.02, 0.002, 0.02]), quat=matrix_to_quat(t_hand[:3, :3]))])


def test_open_fingers_need_10mm_away_from_endpoints_and_2mm_at_them():
    obs = plate_5mm_outside_open_finger()
    expert = GlobalExpert()
    scene = expert._scene(obs, 0.04)
    assert _Scene.ENDPOINT_RADIUS_RAD == 0.2
    assert scene.checker.mesh_fingers and scene.checker.mesh_fingers_clearance_m == _Scene.FINGER_CLEARANCE_M == 0.01
    near = Q.copy()
    near[6] += 0.005  # 0.5 mm of pad motion: required 0.5 mm of the 10 mm, tapered
    far = Q.copy()
    far[6] += 0.3  # the hand turned about its axis: the left finger swings away from the plate
    assert not scene.is_valid(Q)[0]  # 5.5 mm < 10 mm, no endpoint yet
    assert scene.checks.spheres.mesh_fingers_clearance_m == 0.002 and not scene.checks.spheres.in_collision(Q)
    assert scene.strictly_valid(Q[None])[0]  # an endpoint: 2 mm suffice
    assert scene.is_valid(Q)[0] and scene.is_valid(near)[0]  # now within 0.2 rad of an endpoint
    nearish = Q.copy()
    nearish[6] += 0.12  # within 0.2 rad, but 6 mm of the 10 mm required: refused (a flat 2 mm would pass)
    assert scene.checks.spheres.in_collision(nearish) == scene.checks.spheres.in_collision(Q) == False  # noqa: E712
    assert not scene.is_valid(nearish)[0]
    assert expert._scene(obs, 0.04) is scene  # the next solve on this scene forgets the endpoints
    assert not scene.is_valid(Q)[0] and scene.is_valid(far)[0]


def test_paper_width_planning_checker_is_unchanged():
    obs = plate_5mm_outside_open_finger()
    scene = GlobalExpert()._scene(obs)
    assert not scene.checker.mesh_fingers and scene.checker.finger_width == 0.025
    assert scene.is_valid(Q)[0] and scene.strictly_valid(Q[None])[0]
    assert scene._ends.shape == (0, 7)  # nothing registered at the paper's width
