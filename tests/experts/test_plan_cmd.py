"""`mpigen plan`: round trip from our scenes, every per-problem code, pose goals via IK, bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experts.commands.plan import CODE_WORDS
from experts.problem_file import load_problems, problem_to_dict, write_problems
from experts.verify import verify
from mpigen.cli import _run
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose

Q0 = np.asarray(NEUTRAL_CONFIG, dtype=np.float64)


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    """Two problems exported from a generated tabletop scene (goal as config and as pose)."""
    from scenes.generate import generate_scene, make_pairs, scene_rng

    rng = scene_rng(11, 0)
    scene = generate_scene("tabletop", None, rng)
    pair = make_pairs(scene, "neutral", rng, max_pairs=1, job_seed=11)[0]
    problem = pair.problem("forward")
    path = tmp_path_factory.mktemp("plan") / "scene.json"
    write_problems(path, [problem_to_dict(problem, "cfg", "config"), problem_to_dict(problem, "pose", "pose")])
    return path, problem


def _plan(tmp_path, file, *extra):
    out = tmp_path / "result.json"
    code = _run(["plan", str(file), "--expert", "global", "--budget", "0.5", "--out", str(out), *extra])
    return code, json.loads(out.read_text()) if out.exists() else None


def test_round_trip_from_scene_verifies(tmp_path, scene_file, capsys):
    file, problem = scene_file
    code, result = _plan(tmp_path, file, "--render", str(tmp_path / "png"))
    assert code == 0
    by_name = {e["name"]: e for e in result["problems"]}
    cfg = by_name["cfg"]
    assert cfg["status"] == "solved", cfg["error_codes"]
    traj = np.asarray(cfg["trajectory"])
    assert traj.shape == (50, 7)
    assert verify(traj, problem) == ()
    np.testing.assert_allclose(traj[-1], problem.goal.config, atol=1e-9)
    assert cfg["metrics"]["final_position_error_m"] < 0.01 and cfg["plan_time_s"] > 0
    # the result reports the trajectory's duration and quality measures (issue 14), like the index
    assert cfg["metrics"]["duration_s"] > 0 and cfg["metrics"]["first_step_ratio"] > 0.02
    # a goal given as a pose goes through IK: it reaches the pose, maybe with another configuration
    pose = by_name["pose"]
    assert pose["status"] == "solved", pose["error_codes"]
    final = np.asarray(pose["trajectory"])[-1]
    assert np.linalg.norm(eef_pose(final[None])[0, :3, 3] - problem.goal.pose[:3, 3]) < 0.01
    assert result["summary"]["solved"] == 2
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == ["cfg.png", "pose.png"]
    out = capsys.readouterr().out
    assert "solved 2/2 (100.0 %)" in out


def test_each_failure_code(tmp_path):
    hand = eef_pose(Q0[None])[0, :3, 3]
    table = {"center": [0.6, 0, -0.03], "dims": [1.0, 1.6, 0.04]}
    box_on_hand = {"center": hand.tolist(), "dims": [0.1, 0.1, 0.1]}
    q_goal = Q0.copy()
    q_goal[0] = 0.8
    out_of_limits = Q0.copy()
    out_of_limits[3] = 0.5  # joint 4 must be negative
    doc = {"problems": [
        {"name": "start-in-box", "cuboids": [table, box_on_hand], "start": Q0.tolist(), "goal": {"config": q_goal.tolist()}},
        {"name": "goal-out-of-limits", "cuboids": [table], "start": Q0.tolist(), "goal": {"config": out_of_limits.tolist()}},
        {"name": "goal-unreachable", "cuboids": [table], "start": Q0.tolist(),
         "goal": {"pose": {"position": [2.0, 0.0, 0.5], "quat": [0, 1, 0, 0]}}},
        {"name": "fine", "cuboids": [table], "start": Q0.tolist(), "goal": {"config": q_goal.tolist()}},
    ]}
    file = tmp_path / "p.json"
    file.write_text(json.dumps(doc))
    code, result = _plan(tmp_path, file)
    assert code == 0
    codes = {e["name"]: (e["status"], e["error_codes"]) for e in result["problems"]}
    assert codes["start-in-box"] == ("failed", ["start_invalid"])
    assert codes["goal-out-of-limits"] == ("failed", ["goal_invalid"])
    assert codes["goal-unreachable"] == ("failed", ["no_ik"])
    assert codes["fine"] == ("solved", [])
    assert result["summary"]["failure_modes"] == {"goal_invalid": 1, "no_ik": 1, "start_invalid": 1}


def test_malformed_file_one_line_exit_2(tmp_path, capsys):
    doc = {"problems": [{"name": "shelf-3", "start": Q0.tolist(), "goal": {"pose": {"position": [0.5, 0, 0.5], "quat": [1, 0]}}}]}
    file = tmp_path / "bad.json"
    file.write_text(json.dumps(doc))
    out = tmp_path / "result.json"
    assert _run(["plan", str(file), "--expert", "global", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "problem 'shelf-3' (problems[0]): goal.pose.quat:" in err
    assert not out.exists()
    assert _run(["plan", str(file), "--expert", "nope"]) == 2
    assert "--expert must be one of global, hybrid" in capsys.readouterr().err


@pytest.mark.ray
@pytest.mark.slow
def test_workers_through_ray(tmp_path, scene_file):
    file, _ = scene_file
    code, result = _plan(tmp_path, file, "--workers", "2")
    assert code == 0
    assert [e["name"] for e in result["problems"]] == ["cfg", "pose"]
    assert result["summary"]["solved"] == 2
    # the same problems are loaded back unchanged
    assert [p.name for p in load_problems(file)] == ["cfg", "pose"]


def _plate_between_fingers(q: np.ndarray) -> dict:
    """A 2 × 5.5 × 2 cm plate between the finger pads at q: free with the fingers at 0.04, not at 0.025."""
    from robot.kinematics import fk, link_index
    from robot.transforms import matrix_to_quat

    t_hand = fk(q)[link_index("panda_hand")]
    centre = t_hand[:3, :3] @ np.array([0.0, 0.0, 0.09]) + t_hand[:3, 3]
    return {"center": centre.tolist(), "dims": [0.02, 0.055, 0.02], "quat_wxyz": matrix_to_quat(t_hand[:3, :3]).tolist()}


def test_open_grasp_goal_and_why(tmp_path, capsys):
    """The issue's case: a grasp goal with the fingers around an object is goal_invalid at 0.025 (and
    says which link touches which obstacle, by which checker), and solved with finger_width 0.04."""
    table = {"center": [0.6, 0, -0.03], "dims": [1.0, 1.6, 0.04]}
    start = Q0.copy()
    start[0] = 0.8
    plate = _plate_between_fingers(Q0)
    problem = {"cuboids": [table, plate], "start": start.tolist(), "goal": {"config": Q0.tolist()}}
    doc = {"problems": [dict(problem, name="closed"), dict(problem, name="open", finger_width=0.04)]}
    file = tmp_path / "grasp.json"
    file.write_text(json.dumps(doc))
    code, result = _plan(tmp_path, file)
    assert code == 0
    closed, open_ = result["problems"]
    assert closed["error_codes"] == ["goal_invalid"] and open_["status"] == "solved", open_["reasons"]
    (reason,) = closed["reasons"]
    assert reason["code"] == "goal_invalid" and reason["checkers"] == ["pybullet", "FCL"]
    assert {(c["link"], c["obstacle"]) for c in reason["contacts"]} == {
        ("panda_leftfinger", "cuboids[1]"), ("panda_rightfinger", "cuboids[1]")}
    assert "goal: panda_" in reason["message"] and "collides with cuboids[1] (pybullet and FCL" in reason["message"]
    assert "only the fingers touch, at finger_width 0.025 m" in reason["message"]
    assert open_["reasons"] == []
    # verified at the problem's width: the solved trajectory ends around the plate with open fingers
    (p_open,) = [p for p in load_problems(file) if p.name == "open"]
    assert verify(np.asarray(open_["trajectory"]), p_open) == ()
    assert result["summary"]["why"] == {"closed": [reason["message"]]}
    assert f"why closed: {reason['message']}" in capsys.readouterr().out


def test_why_start_in_box_and_joint_limits(tmp_path):
    hand = eef_pose(Q0[None])[0, :3, 3]
    table = {"center": [0.6, 0, -0.03], "dims": [1.0, 1.6, 0.04]}
    box_on_hand = {"center": hand.tolist(), "half_extents": [0.05, 0.05, 0.05]}
    q_goal = Q0.copy()
    q_goal[0] = 0.8
    out_of_limits = Q0.copy()
    out_of_limits[3] = 0.5
    doc = {"problems": [
        {"name": "start-in-box", "cuboids": [table, box_on_hand], "start": Q0.tolist(), "goal": {"config": q_goal.tolist()}},
        {"name": "limits", "cuboids": [table], "start": Q0.tolist(), "goal": {"configs": [out_of_limits.tolist()] * 2}},
        {"name": "unreachable", "start": Q0.tolist(), "goal": {"pose": {"position": [2.0, 0.0, 0.5], "quat_xyzw": [1, 0, 0, 0]}}},
    ]}
    file = tmp_path / "p.json"
    file.write_text(json.dumps(doc))
    _, result = _plan(tmp_path, file)
    box, limits, unreachable = result["problems"]
    (r,) = box["reasons"]
    assert r["code"] == "start_invalid" and r["message"].startswith("start: ")
    assert {c["obstacle"] for c in r["contacts"]} == {"cuboids[1]"} and "panda_hand" in {c["link"] for c in r["contacts"]}
    (r,) = limits["reasons"]
    assert r["joints"] == [4]
    assert r["message"].startswith("goal: all 2 configurations invalid; configs[0]: joint 4 = 0.5000 rad is above its upper limit -0.0698 rad")
    assert unreachable["reasons"] == [{"code": "no_ik", "message": CODE_WORDS["no_ik"]}]


def test_open_grasp_with_little_clearance(tmp_path):
    """Plates 7 and 7.8 cm thick between fingers open at 0.04 (mesh clearance ~3 and 0.9 mm): the
    finger spheres touch both; the expert's planning checker hands finger-only sphere contacts to
    the meshes (2 mm clearance, tapering off at the start and goal), so both goals are accepted and
    the first is solved. A box 4 mm
    beside the hand touches the hand's spheres: the expert refuses that goal and says why."""
    from robot.kinematics import fk, link_index
    from robot.transforms import matrix_to_quat

    t_hand = fk(Q0)[link_index("panda_hand")]
    at = lambda local: (t_hand[:3, :3] @ np.asarray(local) + t_hand[:3, 3]).tolist()  # noqa: E731
    quat = matrix_to_quat(t_hand[:3, :3]).tolist()
    table = {"center": [0.6, 0, -0.03], "dims": [1.0, 1.6, 0.04]}
    start = Q0.copy()
    start[0] = 0.8

    def problem(name, box):
        return {"name": name, "cuboids": [table, box], "start": start.tolist(), "goal": {"config": Q0.tolist()}}

    plate = lambda t: {"center": at([0, 0, 0.09]), "dims": [0.02, t, 0.02], "quat": quat}  # noqa: E731
    beside = {"center": at([0.055, 0, 0.03]), "dims": [0.04, 0.04, 0.04], "quat": quat}
    file = tmp_path / "tight.json"
    file.write_text(json.dumps({"finger_width": 0.04, "problems": [
        problem("7cm", plate(0.07)), problem("7.8cm", plate(0.078)), problem("beside", beside)]}))
    _, result = _plan(tmp_path, file)
    wide, tight, beside_ = result["problems"]
    assert wide["status"] == "solved", wide["reasons"]
    # the snug goal is accepted now (it was goal_invalid); its approach, with the clearance tapered
    # off, may clip a pad by a fraction of a mm between checked points, which verification catches
    assert tight["status"] == "solved" or tight["error_codes"] == ["env_collision"], tight["reasons"]
    assert beside_["error_codes"] == ["goal_invalid"]
    (reason,) = beside_["reasons"]
    assert reason["checkers"] == ["spheres"] and reason["sphere_links"] == ["panda_hand"]
    assert 0.003 < reason["mesh_clearance_m"] < 0.006
    assert reason["message"].startswith("goal: the meshes find it free (4.4 mm clearance) but the expert's sphere model does not")
