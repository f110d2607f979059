"""Issue 14's Hybrid success floors and issue 13's finger width in the fabric.

- The fabric's robot spheres follow the problem's `finger_width` (chain, clearance, rollout and the
  expert's validity test).
- The rescue pass of the Hybrid expert (experts/hybrid/expert.py `_follow`): cubby and dresser
  problems of a fixed job seed that the expert failed before it (smoothing rejections by the fat
  spheres that verification accepts, rollouts that stopped short) are solved, verified, and solved
  bit-identically twice.
"""

from __future__ import annotations

import numpy as np
import pytest

from experts.hybrid.chain import chain_arrays, fk_into
from experts.hybrid.config import HybridExpertConfig
from experts.hybrid.expert import HybridExpert, _free
from experts.hybrid.fabric import FabricController, load_robot_spheres, robot_clearance
from experts.verify import verify
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG
from robot.kinematics import LINK_NAMES, eef_pose, fk
from robot.primitives import Cuboid, Obstacles
from scenes.problem import Candidate, ProblemPair

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
OPEN = 0.04


def _frames(q: np.ndarray, finger_width: float) -> np.ndarray:
    ch = chain_arrays(finger_width)
    out = np.empty((ch.parents.shape[0], 4, 4))
    fk_into(np.array(q, dtype=np.float64), ch.parents, ch.origins, ch.joint_of, out)
    return out


def test_fabric_chain_places_the_fingers_at_the_finger_width():
    left = LINK_NAMES.index("panda_leftfinger")
    for width in (0.0, FINGER_WIDTH, OPEN):
        np.testing.assert_allclose(_frames(Q0, width), fk(Q0[None], width)[0], atol=1e-12)
    moved = np.linalg.norm(_frames(Q0, OPEN)[left, :3, 3] - _frames(Q0, FINGER_WIDTH)[left, :3, 3])
    assert moved == pytest.approx(OPEN - FINGER_WIDTH, abs=1e-9)
    with pytest.raises(ValueError):
        chain_arrays(0.5)


def _box_beside_the_open_finger() -> Obstacles:
    """A 1 cm cube 3 mm inside the fingertip sphere of the left finger opened to 4 cm (at Q0), about
    1 cm clear of every sphere at the default opening (beyond the hand's spheres)."""
    sp = load_robot_spheres()
    left = LINK_NAMES.index("panda_leftfinger")
    idx = np.flatnonzero(sp.frame == left)
    frames = fk(Q0[None], OPEN)[0]
    out_dir = frames[left, :3, 1]  # the left finger slides along its frame's +y
    centres = np.einsum("ij,sj->si", frames[left, :3, :3], sp.center[idx]) + frames[left, :3, 3]
    k = int(np.argmax(sp.center[idx, 2]))  # the fingertip: farthest along the approach axis
    centre = centres[k] + out_dir * (sp.radius[idx][k] - 0.003 + 0.005)
    return Obstacles.from_primitives([Cuboid(center=centre, dims=np.array([0.01, 0.01, 0.01]))])


def test_open_finger_problem_uses_open_finger_spheres():
    obstacles = _box_beside_the_open_finger()
    default = FabricController(obstacles)
    assert default.finger_width == FINGER_WIDTH
    assert robot_clearance(default, Q0[None])[0] > 0.005
    assert robot_clearance(default, Q0[None], OPEN)[0] < 0.0
    assert robot_clearance(FabricController(obstacles, finger_width=OPEN), Q0[None])[0] < 0.0
    hold = eef_pose(Q0[None])
    hold[:, 2, 3] += 0.05  # 5 cm up: the rollout takes steps from inside the cube's reach
    assert default.rollout(Q0, hold, finger_width=OPEN).min_clearance < 0.0 < default.rollout(Q0, hold).min_clearance
    # the expert: the validity test of a problem at 4 cm sees the open fingers touch the cube
    expert = HybridExpert()
    assert _free(expert._scene(obstacles, FINGER_WIDTH), Q0[None])[0]
    assert not _free(expert._scene(obstacles, OPEN), Q0[None])[0]
    goal = Q0 + np.array([0.6, 0, 0, 0, 0, 0, 0])
    pair = ProblemPair(job_seed=0, scene_index=0, pair_index=0, scene_type="tabletop", problem_type="neutral",
                       obstacles=obstacles, start=Candidate(config=Q0, pose=eef_pose(Q0), kind="neutral"),
                       goal=Candidate(config=goal, pose=eef_pose(goal)), finger_width=OPEN)
    forward, backward = expert.solve_pair(pair, np.random.default_rng(0))
    assert forward.error_codes == ("start_invalid",) and backward.error_codes == ("goal_invalid",)


def test_rescue_config_validation():
    from experts.exceptions import ExpertConfigError

    for bad in ({"convergence_candidates": -1}, {"convergence_candidates": 1.5}, {"convergence_reach_m": 0},
                {"convergence_reach_deg": -1.0}, {"convergence_max_joint_rad": 0}, {"smoothing_mesh_fallback": 1}, {"replans": -1},
                {"rescue_max_rotation_deg": 0}, {"rotation_retry_deg": 0}, {"rotation_retry_deg": -1.0},
                {"goal_posture_first": 1}, {"replan_rotation_deg": 0}):
        with pytest.raises(ExpertConfigError, match=next(iter(bad))):
            HybridExpertConfig(**bad)


# Problems of job seed 4711 (configs/paper.yaml's mix; bench/fidelity.py's held-out seed is 424242)
# that the Hybrid expert failed before its rescue pass: (scene index, pair index, direction, the
# codes without the rescue: those of the first variant, the goal-posture rollout since
# `goal_posture_first`; the start-posture one missed position and orientation).
RESCUED = [
    (25, 1, "backward", {"miss_position"}),  # dresser: every rollout stops short
    (26, 1, "forward", {"env_collision"}),  # dresser: the fat spheres reject every smoothing
]


@pytest.mark.parametrize("scene_index, pair_index, direction, old_codes", RESCUED)
def test_rescue_solves_dresser_problems_the_expert_failed(paper_job, paper_pair, scene_index, pair_index, direction, old_codes):
    import dataclasses

    from datagen.sharding import expert_rng

    scene, pair = paper_pair(scene_index, pair_index)
    assert scene.scene_type == "dresser"
    cfg = paper_job.expert_config("hybrid")
    which = 0 if direction == "forward" else 1
    outcomes = {}
    for rescue in (False, True):
        c = cfg if rescue else dataclasses.replace(cfg, smoothing_mesh_fallback=False, convergence_candidates=0,
                                                   replans=0)
        expert = HybridExpert(c)
        outcomes[rescue] = expert.solve_pair(pair, expert_rng(4711, scene_index, pair_index, "hybrid"))[which]
    assert not outcomes[False].accepted and set(outcomes[False].error_codes) == old_codes
    out = outcomes[True]
    assert out.accepted, out.error_codes
    problem = pair.problem(direction)
    assert verify(out.trajectory, problem, config=cfg.verify, symmetric_grasp=cfg.symmetric_grasp) == ()
    assert out.metrics["ee_rotation_deg"] < 270.0
    # deterministic: the same problem and seed give the same trajectory, bit for bit
    again = HybridExpert(cfg).solve_pair(pair, expert_rng(4711, scene_index, pair_index, "hybrid"))[which]
    assert again.accepted and np.array_equal(again.trajectory, out.trajectory)
