"""Hostile but fair input: refused before Ray starts or anything is written, one line, exit 2, fast.

Each case used to hang, run the whole job and then crash, or start Ray and print a traceback.
"""

from __future__ import annotations

import json
import os
import time

import pytest
import yaml

from datagen.config import MAX_PROBLEMS, MAX_SEED, JobConfig, SceneJobConfig
from datagen.exceptions import JobConfigError
from mpigen.cli import _run


def _refused(capsys, argv, out=None, seconds=30.0) -> str:
    import ray

    t0 = time.monotonic()
    code = _run(argv)
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert elapsed < seconds, elapsed
    assert not ray.is_initialized()
    if out is not None:
        assert not os.path.exists(out) or os.path.isfile(out), sorted(os.listdir(out))
    return err[0]


def _yaml(tmp_path, text: str, name="job.yaml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("flags, needle", [
    (["--num-problems", "1000000000000"], f"must be <= {MAX_PROBLEMS}"),
    (["--seed", str(2**63)], f"must be <= {MAX_SEED}"),
    (["--seed", "-1"], "must be >= 0"),
    (["--address", "127.0.0.1:1"], "no Ray cluster reachable"),
    (["--address", "not an address"], "--address must be"),
])
def test_generate_flag_refused(tmp_path, capsys, flags, needle):
    out = tmp_path / "ds"
    line = _refused(capsys, ["generate", "--out", str(out), "--no-progress", *flags], out)
    assert needle in line


@pytest.mark.parametrize("text, needle", [
    ("", "is empty; write `{}`"),
    ("# only a comment\n\n", "is empty"),
    ("seed: 1\nnum_scenes: 2\nseed: 2\n", "key 'seed' is given twice (lines 1 and 3)"),
    ("scenes:\n  max_pairs: 1\n  max_pairs: 2\n", "key 'max_pairs' is given twice"),
    ("scenes:\n  candidates_per_set: 1000000000\n", "scenes.candidates_per_set: must be <= 64"),
    ("scenes:\n  candidates_per_set: 1e9\n", "scenes.candidates_per_set: must be an integer"),
    ("num_scenes: 100000000\n", "num_scenes: must be <="),
    ("problem_timeout_s: 1.0e+12\n", "problem_timeout_s: must be <="),
])
def test_generate_config_refused(tmp_path, capsys, text, needle):
    out = tmp_path / "ds"
    line = _refused(capsys, ["generate", "--config", _yaml(tmp_path, text), "--out", str(out), "--no-progress"], out)
    assert needle in line


def test_empty_mapping_means_defaults(tmp_path):
    from datagen.config import load_job_config

    assert load_job_config(_yaml(tmp_path, "{}\n")) == JobConfig()


def test_bounds_in_the_dataclasses():
    with pytest.raises(JobConfigError, match="seed"):
        JobConfig(seed=2**63)
    JobConfig(seed=2**63 - 1)
    with pytest.raises(JobConfigError, match="num_problems: plans"):  # 2 problems a scene: 25 M scenes
        JobConfig(num_problems=MAX_PROBLEMS, scenes=SceneJobConfig(candidates_per_set=1, max_pairs=1), experts="global")


def test_generate_out_is_a_file_or_under_a_file(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    line = _refused(capsys, ["generate", "--num-problems", "4", "--out", str(f), "--no-progress"])
    assert "is a file, not a folder" in line
    line = _refused(capsys, ["generate", "--num-problems", "4", "--out", str(f / "sub" / "ds"), "--no-progress"])
    assert "which is a file" in line
    assert f.read_text() == "x"


def test_generate_out_not_writable(tmp_path, capsys):
    if os.geteuid() == 0:
        target = "/proc/mpigen-not-writable/ds"  # even root cannot create folders in /proc
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        target = str(ro / "ds")
    line = _refused(capsys, ["generate", "--num-problems", "4", "--out", target, "--no-progress"])
    assert "cannot be created" in line or "not writable" in line


# ----------------------------------------------------------------------------- mpigen plan
@pytest.fixture(scope="module")
def problem_file(tmp_path_factory):
    from experts.problem_file import problem_to_dict, write_problems
    from scenes.generate import generate_scene, make_pairs, scene_rng

    rng = scene_rng(11, 0)
    scene = generate_scene("tabletop", None, rng)
    pair = make_pairs(scene, "neutral", rng, max_pairs=1, job_seed=11)[0]
    path = tmp_path_factory.mktemp("planbad") / "scene.json"
    write_problems(path, [problem_to_dict(pair.problem("forward"), "cfg", "config")])
    return str(path)


@pytest.mark.parametrize("flags, needle", [
    (["--budget", "inf"], "--budget must be a finite number"),
    (["--budget", "nan"], "--budget must be a finite number"),
    (["--budget", "1e9"], "--budget must be a finite number"),
    (["--workers", "100000"], "--workers must be in"),
    (["--seed", str(2**63)], "--seed must be in"),
])
def test_plan_flag_refused(problem_file, capsys, flags, needle):
    assert needle in _refused(capsys, ["plan", problem_file, "--expert", "global", *flags], seconds=20)


def test_plan_outputs_checked_before_planning(problem_file, tmp_path, capsys):
    d = tmp_path / "adir"
    d.mkdir()
    f = tmp_path / "afile.png"
    f.write_text("x")
    line = _refused(capsys, ["plan", problem_file, "--expert", "global", "--out", str(d)], seconds=20)
    assert "is a folder" in line
    line = _refused(capsys, ["plan", problem_file, "--expert", "global", "--render", str(f)], seconds=20)
    assert "is a file" in line
    line = _refused(capsys, ["plan", problem_file, "--expert", "global", "--out", str(tmp_path / "missing" / "dir" /
                                                                                    "x.json")], seconds=20)
    assert "does not exist" in line
    line = _refused(capsys, ["plan", problem_file, "--expert", "global", "--render", str(f / "sub")], seconds=20)
    assert "which is a file" in line
    assert not (tmp_path / "missing").exists() and f.read_text() == "x" and list(d.iterdir()) == []


def test_plan_valid_outputs_still_work(problem_file, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert _run(["plan", problem_file, "--expert", "global", "--budget", "0.5", "--out", str(out),
                 "--render", str(tmp_path / "png" / "deep")]) == 0
    assert json.loads(out.read_text())["summary"]["problems"] == 1
    assert (tmp_path / "png" / "deep" / "cfg.png").exists()
    capsys.readouterr()


def test_yaml_file_loaded_by_the_cli_is_validated_like_the_dataclass(tmp_path, capsys):
    cfg = yaml.safe_dump({"num_scenes": 1, "seed": 2**63})
    assert "seed: must be <=" in _refused(capsys, ["generate", "--config", _yaml(tmp_path, cfg),
                                                   "--out", str(tmp_path / "o")])
