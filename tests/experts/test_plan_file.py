"""The plan problem file: schema validation with clear messages, loading, export round trip."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from experts.exceptions import ProblemFileError
from experts.problem_file import CONVENTIONS, load_problems, parse_problems, problem_to_dict, write_problems
from mpigen.errors import UsageError
from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG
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


# ---- key spellings and the finger opening ---------------------------------------------------------
def _rich_doc():
    """Rotated boxes and cylinders, a pose goal with a support volume and a negative volume."""
    rng = np.random.default_rng(3)

    def quat():
        q = rng.normal(size=4)
        return list(q / np.linalg.norm(q))

    box = lambda c, d: {"center": c, "dims": d, "quat": quat()}  # noqa: E731
    return {
        "problems": [
            {
                "name": "rich",
                "cuboids": [box([0.5, 0.0, 0.1], [0.1, 0.2, 0.3]), box([0.4, -0.3, 0.5], [0.02, 0.5, 0.05])],
                "cylinders": [{"center": [0.5, 0.3, 0.1], "radius": 0.05, "height": 0.2, "quat": quat()}],
                "start": Q0,
                "goal": {
                    "pose": {"position": [0.5, 0.0, 0.4], "quat": quat()},
                    "volume": box([0.5, 0.0, 0.4], [0.2, 0.2, 0.2]),
                    "negative_volumes": [box([0.5, 0.0, 0.2], [0.1, 0.1, 0.1])],
                },
            }
        ]
    }


@pytest.mark.parametrize("convention", list(CONVENTIONS))
@pytest.mark.parametrize("goal_as", ["pose", "config"])
def test_round_trip_of_every_spelling(tmp_path, convention, goal_as):
    doc = _rich_doc()
    if goal_as == "config":
        doc["problems"][0]["goal"] = {"config": list(NEUTRAL_CONFIG + 0.05), "volume": doc["problems"][0]["goal"]["volume"]}
    (p,) = parse_problems(doc)
    entry = problem_to_dict(p, goal_as=goal_as, convention=convention)
    quat_key, size_key, length_key = CONVENTIONS[convention]
    assert quat_key in entry["cuboids"][0] and size_key in entry["cuboids"][0] and length_key in entry["cylinders"][0]
    path = tmp_path / "p.json"
    write_problems(path, [entry])
    (q,) = load_problems(path)
    for name in ("cuboid_centers", "cuboid_dims", "cuboid_quats", "cylinder_centers", "cylinder_radii",
                 "cylinder_heights", "cylinder_quats"):
        np.testing.assert_allclose(getattr(q.obstacles, name), getattr(p.obstacles, name), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(q.goal.pose, p.goal.pose, atol=1e-12)
    for a, b in [(p.goal.volume, q.goal.volume)] + list(zip(p.goal.negative_volumes, q.goal.negative_volumes)):
        np.testing.assert_allclose(np.r_[a.center, a.dims, a.quat], np.r_[b.center, b.dims, b.quat], atol=1e-12)


def test_spellings_mean_what_they_say():
    """quat_xyzw is (x, y, z, w), half_extents are half the dims, length is the cylinder's height."""
    s = np.sqrt(0.5)
    base = {"name": "a", "start": Q0, "goal": {"pose": {"position": [0.5, 0, 0.4], "quat": [0, 1, 0, 0]}}}
    canonical = dict(base, cuboids=[{"center": [0.5, 0, 0.1], "dims": [0.1, 0.2, 0.3], "quat": [s, 0, 0, s]}],
                     cylinders=[{"center": [0.5, 0.3, 0.1], "radius": 0.05, "height": 0.2, "quat": [s, s, 0, 0]}])
    other = dict(base, goal={"pose": {"position": [0.5, 0, 0.4], "quat_xyzw": [1, 0, 0, 0]}},
                 cuboids=[{"center": [0.5, 0, 0.1], "half_extents": [0.05, 0.1, 0.15], "quat_xyzw": [0, 0, s, s]}],
                 cylinders=[{"center": [0.5, 0.3, 0.1], "radius": 0.05, "length": 0.2, "quat_wxyz": [s, s, 0, 0]}])
    (a,), (b,) = parse_problems({"problems": [canonical]}), parse_problems({"problems": [other]})
    assert a.obstacles == b.obstacles
    np.testing.assert_allclose(a.goal.pose, b.goal.pose, atol=1e-15)
    np.testing.assert_allclose(b.obstacles.cuboid_dims[0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(b.obstacles.cylinder_heights, [0.2])


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda d: d["problems"][0]["cuboids"][0].update(half_extents=[0.05] * 3),
         r"^problem 'a' \(problems\[0\]\): cuboids\[0\]: ambiguous, has dims full side lengths and half_extents half side lengths: give only one$"),
        (lambda d: d["problems"][0]["cylinders"][0].update(length=0.2),
         r"^problem 'a' \(problems\[0\]\): cylinders\[0\]: ambiguous, has height .* and length .*: give only one$"),
        (lambda d: d["problems"][0]["cuboids"][0].update(quat_xyzw=[0, 0, 0, 1]),
         r"cuboids\[0\]: ambiguous, has quat \(w, x, y, z\) and quat_xyzw \(x, y, z, w\): give only one$"),
        (lambda d: d["problems"][1]["goal"]["pose"].update(quat_wxyz=[0, 1, 0, 0]),
         r"^problem 'b' \(problems\[1\]\): goal.pose: ambiguous, has quat .* and quat_wxyz .*: give only one$"),
        (lambda d: d["problems"][1]["goal"]["pose"].pop("quat"),
         r"problem 'b' .*goal.pose: needs one of quat, quat_wxyz, quat_xyzw$"),
        (lambda d: d["problems"][0]["cuboids"][0].pop("dims"), r"cuboids\[0\]: needs one of dims, half_extents$"),
        (lambda d: d["problems"][0]["cylinders"][0].pop("height"), r"cylinders\[0\]: needs one of height, length$"),
        (lambda d: d["problems"][0].update(finger_width=0.05), r"problem 'a' \(problems\[0\]\): finger_width: .*maximum"),
        (lambda d: d.update(finger_width=-0.01), r"problem file: finger_width: .*minimum"),
    ],
)
def test_ambiguous_or_missing_spellings_one_line(edit, expected):
    doc = copy.deepcopy(_doc())
    edit(doc)
    with pytest.raises(ProblemFileError, match=expected) as info:
        parse_problems(doc)
    assert "\n" not in str(info.value)


def test_finger_width_file_and_problem_level(tmp_path):
    doc = _doc()
    a, b, c = parse_problems(doc)
    assert a.finger_width == b.finger_width == FINGER_WIDTH == 0.025
    doc = dict(_doc(), finger_width=0.04)
    doc["problems"][1]["finger_width"] = 0.0
    a, b, c = parse_problems(doc)
    assert (a.finger_width, b.finger_width, c.finger_width) == (0.04, 0.0, 0.04)
    path = tmp_path / "w.json"
    write_problems(path, [problem_to_dict(p, goal_as=p.goal.kind) for p in (a, b, c)])
    assert [p.finger_width for p in load_problems(path)] == [0.04, 0.0, 0.04]
    # an exported PlanningProblem (no width of its own) reads back at the default unless one is given
    entry = problem_to_dict(a, finger_width=0.03)
    assert entry["finger_width"] == 0.03


def test_single_problem_doc_keeps_the_file_width():
    """`mpigen plan --workers N` ships each problem alone to a Ray task: the file's width goes too."""
    from experts.commands.plan import single_problem_doc

    doc = dict(_doc(), finger_width=0.04)
    doc["problems"][2]["finger_width"] = 0.01
    widths = [parse_problems(single_problem_doc(doc, i))[0].finger_width for i in range(3)]
    assert widths == [0.04, 0.04, 0.01]
