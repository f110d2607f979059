"""Job config: YAML -> typed config; malformed input is one line naming the field, exit 2, nothing written."""

from __future__ import annotations

import pytest
import yaml

from datagen.config import JobConfig, demo_config, load_job_config
from datagen.exceptions import JobConfigError
from mpigen.cli import _run

REPO = __import__("pathlib").Path(__file__).resolve().parents[2]


def test_defaults_and_round_trip():
    cfg = JobConfig()
    again = JobConfig.from_mapping(cfg.to_dict())
    assert again == cfg
    assert cfg.expert_names == ("global", "hybrid")
    content = cfg.to_dict(content_only=True)
    assert "ray" not in content and "output" not in content and content["total_scenes"] == cfg.total_scenes


def test_first_shard_scenes_in_the_manifest_only_when_set():
    assert JobConfig().first_shard_scenes == 1 and JobConfig().to_dict()["first_shard_scenes"] == 1
    assert "first_shard_scenes" not in JobConfig(first_shard_scenes=0).to_dict(content_only=True)


def test_resume_keeps_the_layout_of_a_dataset_begun_before_first_shard_scenes(tmp_path):
    """A manifest whose job lacks first_shard_scenes (written before it) resumes with 0: the shards
    it committed keep their scenes, so --resume redoes exactly the missing ones."""
    from datagen.driver import _dataset_layout
    from schemas.synthetic import synthetic_shard
    from schemas.writer import DatasetWriter

    old = JobConfig(num_scenes=12, scenes_per_shard=4, first_shard_scenes=0, output=str(tmp_path / "old"))
    writer = DatasetWriter(old.output, job=old.to_dict(content_only=True))
    writer.start()
    writer.write_shard(synthetic_shard(0, 0))
    resumed = _dataset_layout(old.replace(first_shard_scenes=1), log=lambda m: None)
    assert resumed.first_shard_scenes == 0 and resumed.to_dict(content_only=True) == old.to_dict(content_only=True)
    new = JobConfig(num_scenes=12, scenes_per_shard=4, output=str(tmp_path / "new"))
    writer = DatasetWriter(new.output, job=new.to_dict(content_only=True))
    writer.start()
    writer.write_shard(synthetic_shard(0, 0))
    assert _dataset_layout(new, log=lambda m: None) == new


def test_resume_keeps_the_scenes_per_shard_of_the_dataset(tmp_path):
    """A dataset begun with another shard size (a `--num-problems` job before its shards were sized
    from the job: 4 scenes) resumes with its own, so the committed shards stay and only the missing
    ones are redone; the shard assignment of the resumed job is the dataset's."""
    from datagen.driver import _dataset_layout
    from datagen.sharding import job_shards
    from schemas.synthetic import synthetic_shard
    from schemas.writer import DatasetWriter

    old = JobConfig(num_problems=400, scenes_per_shard=4, output=str(tmp_path / "old"))
    writer = DatasetWriter(old.output, job=old.to_dict(content_only=True))
    writer.start()
    writer.write_shard(synthetic_shard(0, 0))
    logged = []
    resumed = _dataset_layout(old.replace(scenes_per_shard=64), log=logged.append)
    assert resumed == old and job_shards(resumed) == job_shards(old) and "scenes_per_shard = 4" in logged[0]
    fresh = JobConfig(num_problems=400, scenes_per_shard=64, output=str(tmp_path / "fresh"))
    assert _dataset_layout(fresh, log=logged.append) == fresh  # nothing committed: the config's layout


def test_num_problems_jobs_size_their_shards_from_the_job():
    """`mpigen generate --num-problems N` (the demo config scaled up) writes shards of about
    JOB_SHARD_PROBLEMS problems (the demo's 4 scenes a shard made 28 shards of a 400-problem job);
    the first shard of each split stays 1 scene (early first commit); explicit configs keep theirs;
    the problems (ids, splits, scene order) are those of the demo layout."""
    import argparse

    from datagen.commands.generate import add_arguments, build_config
    from datagen.config import JOB_SHARD_PROBLEMS, job_scenes_per_shard
    from datagen.sharding import job_shards

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    cfg = build_config(parser.parse_args(["--num-problems", "400"]))
    assert cfg.scenes_per_shard == JOB_SHARD_PROBLEMS // 4 == job_scenes_per_shard(4, 4) and cfg.first_shard_scenes == 1
    shards, demo = job_shards(cfg), job_shards(cfg.replace(scenes_per_shard=4))
    assert len(shards) == 6 and len(demo) == 28
    assert sorted(i for s in shards for i in s.scene_indices) == sorted(i for s in demo for i in s.scene_indices)
    assert {i: s.split for s in shards for i in s.scene_indices} == {i: s.split for s in demo for i in s.scene_indices}
    assert build_config(parser.parse_args(["--num-problems", "400", "--expert", "global"])).scenes_per_shard == 128
    assert build_config(parser.parse_args([])).scenes_per_shard == 4  # the demo itself
    paper = build_config(parser.parse_args(["--config", str(REPO / "configs" / "paper.yaml"), "--num-problems", "400"]))
    assert paper.scenes_per_shard == 64  # its own
    assert job_scenes_per_shard(10_000, 4) == 4 and job_scenes_per_shard(1, 4) == JOB_SHARD_PROBLEMS


def test_demo_yaml_equals_builtin_demo():
    cfg = load_job_config(str(REPO / "configs" / "demo.yaml"))
    assert cfg.to_dict(content_only=True) == demo_config().to_dict(content_only=True)
    assert {st for st, _ in cfg.scenes.mix_entries()} == {"tabletop", "cubby", "merged_cubby", "dresser"}
    assert cfg.total_scenes == 8 and cfg.problems_per_scene == 4


def test_dashboard_only_when_asked():
    """Ray's dashboard (and so Ray's full local cluster instead of a lean one) only with
    `--dashboard` or `ray.include_dashboard: true`: not by default, not for the shipped configs;
    the flag changes no dataset identity."""
    import argparse

    from datagen.commands.generate import add_arguments, build_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert JobConfig().ray.include_dashboard is False
    for path in sorted((REPO / "configs").glob("*.yaml")):
        assert load_job_config(str(path)).ray.include_dashboard is False, path
    for argv in ([], ["--config", str(REPO / "configs" / "paper.yaml"), "--num-problems", "400"]):
        plain, asked = build_config(parser.parse_args(argv)), build_config(parser.parse_args([*argv, "--dashboard"]))
        assert not plain.ray.include_dashboard and asked.ray.include_dashboard
        assert asked.to_dict(content_only=True) == plain.to_dict(content_only=True)
        assert asked.ray.lean_local and _only_dashboard_differs(asked, plain)


def _only_dashboard_differs(asked, plain) -> bool:
    """Only include_dashboard differs between the two configs."""
    import dataclasses

    same_ray = dataclasses.replace(asked.ray, include_dashboard=False) == plain.ray
    return same_ray and asked.replace(ray=plain.ray) == plain


@pytest.mark.parametrize("values, field", [
    ({"split": {"train": "x"}}, "split.train"),
    ({"split": {"train": 0.5}}, "split"),
    ({"experts": "fancy"}, "experts"),
    ({"scenes": {"mix": {"kitchen/neutral": 1.0}}}, "scenes.mix"),
    ({"scenes": {"types": {"cubby": {"no_such": 1}}}}, "scenes.types.cubby"),
    ({"expert_configs": {"global": {"planner_budget_s": -1}}}, "expert_configs.global"),
    ({"expert_configs": {"global": {"smoothing": {"bogus": 1}}}}, "expert_configs.global.smoothing.bogus"),
    ({"expert_configs": {"other": {}}}, "expert_configs.other"),
    ({"ray": {"max_in_flight": 0}}, "ray.max_in_flight"),
    ({"num_problems": None, "num_scenes": None}, "num_problems"),
    ({"nmu_problems": 3}, "nmu_problems"),
    ({"debug_hang_problem_ids": ["a"]}, "debug_hang_problem_ids"),
    ({"first_shard_scenes": -1}, "first_shard_scenes"),
])
def test_malformed_field_is_named(values, field):
    with pytest.raises(JobConfigError, match=rf"job config field {field}\b"):
        JobConfig.from_mapping(values)


def test_cli_malformed_config_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "job.yaml"
    bad.write_text(yaml.safe_dump({"split": {"train": 2.0}}))
    out = tmp_path / "ds"
    assert _run(["generate", "--config", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "split.train" in err[0]
    assert not out.exists()
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    assert _run(["generate", "--config", str(tmp_path / "bad.yaml"), "--out", str(out)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert _run(["generate", "--expert", "nope"]) == 2
    assert not out.exists()


def test_cli_existing_dataset_needs_resume(tmp_path, capsys):
    from schemas.synthetic import synthetic_shard
    from schemas.writer import DatasetWriter

    w = DatasetWriter(tmp_path / "ds", {"seed": 0})
    w.write_shard(synthetic_shard(0, 0))
    before = sorted(p.name for p in (tmp_path / "ds" / "shards").iterdir())
    assert _run(["generate", "--out", str(tmp_path / "ds"), "--seed", "3"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "ds" / "shards").iterdir()) == before
    assert _run(["generate", "--out", str(tmp_path / "ds"), "--seed", "3", "--resume"]) == 2
    assert "differs" in capsys.readouterr().err


def test_stats_and_validate_on_missing_dataset_exit_2(tmp_path, capsys):
    assert _run(["stats", str(tmp_path / "none")]) == 2
    assert _run(["validate", str(tmp_path / "none")]) == 2
    assert _run(["stats", str(tmp_path), "--plot", "x.jpg"]) == 2


def test_driver_side_imports_no_ompl():
    """The driver validates configs and runs Ray, but only Ray workers (solver processes) import OMPL."""
    import subprocess
    import sys

    code = ("import sys; from datagen.commands import generate; import datagen.driver, datagen.tasks, "
            "datagen.stats, datagen.validate; from datagen.config import demo_config, load_job_config; "
            "c = demo_config(); [c.expert_config(n) for n in c.expert_names]; "
            "load_job_config(%r); print('ompl' in sys.modules)" % str(REPO / "configs" / "paper.yaml"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_a_job_config_validates_without_the_experts_numerics():
    """The driver validates the experts' configs (bad input: exit 2 before Ray starts) by their
    config modules alone: no expert module, no scipy.interpolate (the smoothing splines), no numba
    (the fabric kernels): ≈ 0.8 CPU-s of every job's driver before."""
    import subprocess
    import sys

    code = ("import sys; from datagen.config import load_job_config; "
            f"cfg = load_job_config({str(REPO / 'configs' / 'paper.yaml')!r}); "
            "cfg.expert_config('global'); cfg.expert_config('hybrid'); "
            "print(sorted(m for m in ('scipy.interpolate', 'numba', 'experts.hybrid.expert', "
            "'experts.global_expert.expert', 'ompl') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
