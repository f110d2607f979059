"""The plan problem file: schema validation with clear messages, loading, export round trip."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from experts.exceptions import ProblemFileError
from experts.problem_file import load_problems, parse_problems, problem_to_dict, write_problems
from mpigen.errors import UsageError
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import eef_pose

Q0 = list(NEUTRAL_CONFIG)


def _doc():
    q1 = list(NEUTRAL_CONFIG + 0.1)
    return {
        "problems": [
            {
                "name": "a",
                "cuboids": [{"center": [0.5, 0, 0.1], "dims": [0.1, 0.1, 0.1], "quat": [1, 0, 0, 0]}],
                "cylinders": [{"center": [0.5, 0.3, 0.1], "radius": 0.05, "height": 0.2}],
                "start": Q0,
                "goal": {"config": q1},
            },
            {"name": "b", "start": Q0, "goal": {"pose": {"position": [0.5, 0.0, 0.4], "quat": [0, 1, 0, 0]}}},
            {"name": "c", "start": Q0, "goal": {"configs": [q1, Q0]}},
        ]
    }


def test_load_kinds(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(_doc()))
    a, b, c = load_problems(path)
    assert a.goal.kind == "config" and a.goal_configs.shape == (1, 7)
    assert a.obstacles.num_cuboids == 1 and a.obstacles.num_cylinders == 1
    np.testing.assert_allclose(a.goal.pose, eef_pose(a.goal_configs[:1])[0])
    assert b.goal.kind == "pose" and b.goal_configs.shape == (0, 7) and b.goal.config is None
    np.testing.assert_allclose(b.goal.pose[:3, 3], [0.5, 0.0, 0.4])
    assert c.target_from_configs and c.goal_configs.shape == (2, 7)


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d["problems"][1]["goal"]["pose"].update(quat=[1, 0, 0]), r"problem 'b' \(problems\[1\]\): goal.pose.quat: .*too short"),
        (lambda d: d["problems"][0].update(start=Q0[:6]), r"problem 'a' \(problems\[0\]\): start: .*too short"),
        (lambda d: d["problems"][0]["cuboids"][0].update(dims=[0.1, -1, 0.1]), r"problem 'a' .*cuboids\[0\].dims\[1\]: .*minimum"),
        (lambda d: d["problems"][2].update(goal={}), r"problem 'c' \(problems\[2\]\): goal: "),
        (lambda d: d["problems"][2].update(goal={"config": Q0, "configs": [Q0]}), r"problem 'c' .*goal: has config, configs: give exactly one"),
        (lambda d: d["problems"][0].update(colour="red"), r"problem 'a' .*unknown field.*colour"),
        (lambda d: d["problems"][1].pop("start"), r"problem 'b' .*'start' is a required property"),
        (lambda d: d["problems"][1]["goal"]["pose"].update(quat=[0, 0, 0, 0]), r"problem 'b' .*goal.pose.quat: quaternion must be non-zero"),
        (lambda d: d["problems"][2].update(name="a"), r"problem 'a' \(problems\[2\]\): name: already used by problems\[0\]"),
        (lambda d: d.update(problems=[]), r"problem file: problems: .*"),
    ],
)
def test_malformed_files_name_problem_and_field(edit, expected):
    doc = copy.deepcopy(_doc())
    edit(doc)
    with pytest.raises(ProblemFileError, match=expected) as info:
        parse_problems(doc)
    assert isinstance(info.value, UsageError)
    assert "\n" not in str(info.value)


def test_not_json_and_missing(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProblemFileError, match="not valid JSON"):
        load_problems(bad)
    with pytest.raises(FileNotFoundError):
        load_problems(tmp_path / "nope.json")


def test_export_round_trip(tmp_path):
    problems = parse_problems(_doc())
    entries = [problem_to_dict(p, goal_as=kind) for p, kind in zip(problems, ["config", "pose", "configs"])]
    path = tmp_path / "out.json"
    write_problems(path, entries)
    again = load_problems(path)
    for p, q in zip(problems, again):
        assert p.name == q.name and p.goal.kind == q.goal.kind
        np.testing.assert_allclose(p.goal.pose, q.goal.pose, atol=1e-12)
        np.testing.assert_array_equal(p.start_config, q.start_config)
        assert p.obstacles == q.obstacles
