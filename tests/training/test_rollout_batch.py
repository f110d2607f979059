"""The batched judge (training.rollout.evaluate_scene, experts.verify.verify_batch) gives exactly the
rows of the per-trajectory one (evaluate_trajectory, i.e. experts.verify.verify) on rollouts that
fail in every way: self-colliding folds, obstacle hits, joint limits, misses, one-configuration
trajectories, and on ones that pass."""

from __future__ import annotations

import numpy as np
import torch

from experts.verify import VerifyConfig, self_contact, verify_batch
from robot.constants import REAL_JOINT_LIMITS
from robot.kinematics import eef_pose
from robot.primitives import Obstacles
from training.model import MotionPolicyNetwork, policy_config
from training.pointcloud import FaceTable
from training.rollout import (
    RolloutConfig, SceneCheckers, evaluate_scene, evaluate_trajectory, load_split_problems, rollout,
)
from training.stream import PRIMITIVE_KEYS


def _same(a: dict, b: dict) -> bool:
    nan = lambda v: isinstance(v, float) and v != v  # noqa: E731
    return a.keys() == b.keys() and all(a[k] == b[k] or (nan(a[k]) and nan(b[k])) for k in a)


def _random_moves(rng: np.random.Generator, n: int, steps: int = 30) -> np.ndarray:
    """(n, steps, 7) straight joint-space moves between uniform in-limit configurations (many fold
    the arm into itself)."""
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    a, b = rng.uniform(lo, hi, (n, 7)), rng.uniform(lo, hi, (n, 7))
    s = np.linspace(0.0, 1.0, steps)[None, :, None]
    return a[:, None] + (b - a)[:, None] * s


def _scene_paths(part, scene: int, policy, rng) -> tuple[list[np.ndarray], np.ndarray]:
    """Paths of one scene: stored trajectories, untrained-policy rollouts from their starts, random
    folds, a joint-limit excursion, a one-configuration path; targets: the stored ones (reached by
    the stored trajectories), repeated."""
    idx = np.flatnonzero(part.scene_row == scene)
    faces = FaceTable.from_arrays(*(part.primitives[k] for k in PRIMITIVE_KEYS))
    rolled, _ = rollout(policy, part.trajectories[idx, 0], part.targets[idx], faces, part.scene_row[idx],
                        config=RolloutConfig(max_steps=12), rng=np.random.default_rng(0))
    stored = list(part.trajectories[idx])
    beyond = stored[0].copy()
    beyond[10:14, 0] = REAL_JOINT_LIMITS[0, 1] + 0.05
    paths = stored + rolled + list(_random_moves(rng, 10)) + [beyond, stored[1][-1:]]
    reached = np.stack([eef_pose(np.asarray(p[-1], np.float64)[None])[0] for p in paths[-12:-2]])
    targets = np.concatenate([part.targets[idx], part.targets[idx], reached, part.targets[idx[:1]],
                              part.targets[idx[1:2]]])
    return paths, targets


def test_batched_judge_equals_verify_per_trajectory(tiny_dataset):
    torch.manual_seed(0)
    policy = MotionPolicyNetwork(policy_config("tiny"))
    rng = np.random.default_rng(7)
    part = load_split_problems(tiny_dataset, "train")[0]
    checkers = None
    batched, single, decided = [], [], []
    for scene in np.unique(part.scene_row):
        obstacles = Obstacles.from_arrays(*(part.primitives[k][scene] for k in PRIMITIVE_KEYS))
        checkers = SceneCheckers(obstacles) if checkers is None else checkers
        checkers.set_obstacles(obstacles)
        paths, targets = _scene_paths(part, scene, policy, rng)
        batched += evaluate_scene(paths, targets, checkers)
        single += [evaluate_trajectory(p, t, checkers) for p, t in zip(paths, targets)]
        decided += list(self_contact([np.asarray(p, np.float64) for p in paths], checkers.screen, checkers.ensemble))
    checkers.close()
    assert len(batched) == len(single) == 36
    assert all(_same(a, b) for a, b in zip(batched, single))
    codes = {c for r in single for c in r["error_codes"]}
    assert {"self_collision", "env_collision", "joint_limit", "miss_position"} <= codes
    assert any(r["success"] for r in single) and not all(r["success"] for r in single)
    # the screen decided some self collisions, and left others (if any) and the free paths to the certificate
    assert any(decided) and not all(decided)
    assert all(r["self_collision"] for r, d in zip(single, decided) if d)


def test_verify_batch_without_the_certified_self_check_equals_verify():
    """With the sampled self check (certify_self=False) there is no screen: verify's own steps."""
    from experts.verify import verify
    from scenes.problem import Candidate, PlanningProblem

    obstacles = Obstacles.from_arrays([[0.5, 0.0, 0.3]], [[0.2, 0.2, 0.2]], [[1, 0, 0, 0]], np.zeros((0, 3)), [], [],
                                      np.zeros((0, 4)))
    paths = list(_random_moves(np.random.default_rng(3), 6, steps=12))
    problems = [PlanningProblem(start_config=p[0], goal=Candidate(config=p[-1], pose=eef_pose(p[-1][None])[0]),
                                obstacles=obstacles) for p in paths]
    for cfg in (VerifyConfig(certify_self=False), VerifyConfig()):
        got = [r.codes for r in verify_batch(paths, problems, config=cfg)]
        assert got == [verify(p, q, config=cfg) for p, q in zip(paths, problems)]
    assert verify_batch([], []) == []
