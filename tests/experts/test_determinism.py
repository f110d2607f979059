"""Deterministic termination: the same problem and seed give bit-identical trajectories.

Both experts default to ``termination="iterations"`` (AIT* stopped after a count of termination
checks, never by the wall clock), so a solve is a pure function of (problem, rng seed) whatever the
machine's load and whatever was solved before in the process. The wall clock is only a safety cap,
and when it fires the planner returns no path (the expert records ``timeout``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Obstacles
from scenes.problem import Candidate, ProblemPair

REPO = Path(__file__).resolve().parents[2]
Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)
SEED = 5


def _scene_pair(scene_type: str, job_seed: int):
    """The first ProblemPair of the first accepted scene of `scene_type` (fixed seeds)."""
    from scenes.exceptions import ScenesError
    from scenes.generate import generate_scene, make_pairs, scene_rng

    for index in range(20):
        rng = scene_rng(job_seed, index)
        try:
            scene = generate_scene(scene_type, None, rng)
            pairs = make_pairs(scene, "neutral", rng, max_pairs=1, job_seed=job_seed, scene_index=index)
        except ScenesError:
            continue
        if pairs:
            return pairs[0]
    raise AssertionError(f"no {scene_type} scene in 20 tries")


def _wall_pair() -> ProblemPair:
    """A hand-built tabletop pair (a wall between the two hands): solved first to give the process a history."""
    def cand(j0):
        q = Q0.copy()
        q[0] = j0
        return Candidate(config=q, pose=eef_pose(q[None])[0], kind="neutral")

    hand = eef_pose(Q0[None])[0, :3, 3]
    obstacles = Obstacles.from_primitives([
        Cuboid(center=[0.6, 0.0, -0.03], dims=[1.0, 1.6, 0.04]),
        Cuboid(center=[hand[0] + 0.05, 0.0, 0.25], dims=[0.3, 0.04, 0.5]),
    ])
    return ProblemPair(0, 0, 0, "tabletop", "neutral", obstacles, cand(-0.8), cand(0.8))


def _trajectories(outcomes) -> list[np.ndarray | None]:
    return [o.trajectory for o in outcomes]


def _assert_identical(a, b):
    assert [o.error_codes for o in a] == [o.error_codes for o in b]
    for ta, tb in zip(_trajectories(a), _trajectories(b)):
        assert (ta is None) == (tb is None)
        if ta is not None:
            assert ta.dtype == tb.dtype and np.array_equal(ta, tb)


@pytest.fixture(scope="module")
def cubby_pair():
    return _scene_pair("cubby", 3)


@pytest.mark.parametrize("name", ["global", "hybrid"])
def test_same_seed_twice_in_one_process_gives_identical_trajectories(name, cubby_pair):
    from experts.registry import get_expert

    expert = get_expert(name)
    assert (expert.config.termination if name == "global" else expert.config.planner.termination) == "iterations"
    first = expert.solve_pair(cubby_pair, np.random.default_rng(SEED))
    assert any(o.accepted for o in first), [o.error_codes for o in first]
    expert.solve_pair(_wall_pair(), np.random.default_rng(SEED + 1))  # another problem in between
    again = get_expert(name).solve_pair(cubby_pair, np.random.default_rng(SEED))  # and a fresh expert
    _assert_identical(first, again)


_CHILD = textwrap.dedent("""
    import json, os, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_determinism import _scene_pair
    from experts.registry import get_expert
    pair = _scene_pair("cubby", 3)
    out = {{}}
    for name in ("hybrid", "global"):   # the other order than the parent process
        for d, o in zip(("forward", "backward"), get_expert(name).solve_pair(pair, np.random.default_rng({seed}))):
            out[f"{{name}}/{{d}}"] = None if o.trajectory is None else o.trajectory.tolist()
    with open(sys.argv[1], "w") as f:
        json.dump(out, f)
    sys.stdout.flush()
    os._exit(0)
""")


def test_same_seed_in_another_process_gives_identical_trajectories(cubby_pair, tmp_path):
    from experts.registry import get_expert

    out = tmp_path / "child.json"
    script = _CHILD.format(tests=str(Path(__file__).parent), seed=SEED)
    child = subprocess.run([sys.executable, "-c", script, str(out)], cwd=REPO, capture_output=True, text=True,
                           timeout=120)
    assert child.returncode == 0, child.stderr[-2000:]
    theirs = json.loads(out.read_text())
    for name in ("global", "hybrid"):
        for d, o in zip(("forward", "backward"), get_expert(name).solve_pair(cubby_pair, np.random.default_rng(SEED))):
            other = theirs[f"{name}/{d}"]
            assert (o.trajectory is None) == (other is None), (name, d)
            if other is not None:
                # JSON round-trips float64 exactly (shortest repr), so equality is bit equality
                assert np.array_equal(o.trajectory, np.asarray(other, dtype=np.float64)), (name, d)


def test_joint_planner_iterations_mode_is_reproducible_and_the_cap_gives_no_path():
    from experts.global_expert.expert import GlobalExpert

    pair = _wall_pair()
    expert = GlobalExpert()
    scene = expert._scene(pair.obstacles)
    planner = expert._planner(scene)
    a, b = pair.start.config, pair.goal.config[None]
    kw = dict(seed=9, termination="iterations", max_iterations=3000, patience_iterations=400)
    r1, r2 = planner.plan(a, b, **kw), planner.plan(a, b, **kw)
    assert r1.path is not None and np.array_equal(r1.path, r2.path) and r1.iterations == r2.iterations
    assert r1.iterations <= 3000 and not r1.hit_deadline
    # the same plan under a tiny wall-clock budget_s: iterations mode ignores it only as a budget ...
    # ... a safety cap that fires gives no path at all (a timeout), never a shorter search's path
    t0 = time.perf_counter()
    capped = planner.plan(a, b, seed=9, termination="iterations", max_iterations=10**9, patience_iterations=10**9,
                          deadline=time.perf_counter() + 0.2)
    assert capped.path is None and capped.hit_deadline and time.perf_counter() - t0 < 5.0
    with pytest.raises(ValueError, match="max_iterations"):
        planner.plan(a, b, seed=9, termination="iterations")


def test_se3_planner_iterations_mode_is_reproducible_and_the_cap_gives_no_path():
    from dataclasses import replace

    from experts.hybrid.config import SE3PlannerConfig
    from experts.hybrid.expert import _seed_ompl
    from experts.hybrid.gripper import GripperChecker
    from experts.hybrid.se3_planner import plan_se3_result

    start = eef_pose(Q0)
    start[:3, 3] = [0.5, -0.25, 0.35]
    goal = start.copy()
    goal[:3, 3] = [0.5, 0.25, 0.35]
    wall = Cuboid(center=np.array([0.5, 0.0, 0.3]), dims=np.array([0.3, 0.04, 0.6]))
    checker = GripperChecker(Obstacles.from_primitives([wall]), margin=0.0)
    config = SE3PlannerConfig(max_iterations=3000, convergence_patience_iterations=300)
    results = []
    for _ in range(2):
        _seed_ompl(4)
        results.append(plan_se3_result(start, goal, checker.gripper_collision, config))
    r1, r2 = results
    assert r1.poses is not None and np.array_equal(r1.poses, r2.poses) and r1.iterations == r2.iterations
    _seed_ompl(4)
    endless = replace(config, max_iterations=10**9, convergence_patience_iterations=10**9)
    capped = plan_se3_result(start, goal, checker.gripper_collision, endless, deadline=time.perf_counter() + 0.2)
    assert capped.poses is None and capped.hit_deadline


def test_expert_records_timeout_when_the_safety_cap_fires():
    from experts import result as rc
    from experts.global_expert.config import GlobalExpertConfig
    from experts.registry import get_expert

    config = GlobalExpertConfig(max_iterations=10**9, convergence_patience_iterations=10**9,
                                retreat_after_iterations=10**9, planner_budget_s=0.3, time_limit_s=0.3)
    fwd, bwd = get_expert("global", config).solve_pair(_wall_pair(), np.random.default_rng(0))
    assert fwd.error_codes == (rc.TIMEOUT,) and bwd.error_codes == (rc.TIMEOUT,)
    assert fwd.trajectory is None


def test_config_validation():
    from experts.exceptions import ExpertConfigError
    from experts.global_expert.config import GlobalExpertConfig
    from experts.hybrid.config import SE3PlannerConfig

    with pytest.raises(ExpertConfigError, match="termination"):
        GlobalExpertConfig(termination="wall")
    with pytest.raises(ExpertConfigError, match="max_iterations"):
        GlobalExpertConfig(max_iterations=0)
    with pytest.raises(ExpertConfigError, match="convergence_patience_iterations"):
        SE3PlannerConfig(convergence_patience_iterations=1.5)
    assert GlobalExpertConfig().with_budget(1.0).max_iterations == GlobalExpertConfig().max_iterations // 2
