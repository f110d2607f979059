"""bench/learn.py (the learning-outcome benchmark) at its test size, and the trainer's time budget."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from training.synthetic import write_synthetic_dataset
from training.trainer import TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[2]
POLICY_KEYS = ("success_pct", "env_collision_pct", "self_collision_pct", "position_error_cm_median",
               "orientation_error_deg_median")


def _learn():
    spec = importlib.util.spec_from_file_location("bench_learn", ROOT / "bench" / "learn.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_learn"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def split_dataset(tmp_path_factory) -> str:
    """Synthetic train and test shards (2 scenes × 2 problems each) through the real schemas writer."""
    path = tmp_path_factory.mktemp("learn") / "ds"
    return write_synthetic_dataset(path, shards=1, scenes_per_shard=2, problems_per_scene=2,
                                   splits=("train", "test"), seed=11, max_cuboids=3, max_cylinders=1)


def _last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


@pytest.mark.slow  # ~12 s on an idle 2-core machine, ~35 s under load
def test_compare_same_dataset_twice_is_reproducible(split_dataset, tmp_path, capsys):
    """--compare A A with one seed: two independent trainings and rollouts give identical figures
    (the benchmark is reproducible with a seed), a side-by-side table, the PNG and the JSON line."""
    learn = _learn()
    out = tmp_path / "out"
    code = learn.main(["--size", "tiny", "--compare", split_dataset, split_dataset, "--out", str(out),
                       "--results", str(tmp_path / "r.json"), "--quiet", "--seed", "3"])
    assert code == 0
    text = capsys.readouterr().out
    line = _last_json(text)
    assert line == json.loads((tmp_path / "r.json").read_text())
    a, b = line["compare"]
    for key in POLICY_KEYS:
        assert a[key] == b[key] and a[f"untrained_{key}"] == b[f"untrained_{key}"]
    assert a["final_loss"] == b["final_loss"] and a["train_samples"] == b["train_samples"] == 4 * 8
    assert line["test_problems"] == 4 and line["eval_data"] == split_dataset
    assert "| metric |" in text and "| experts (stored trajectories) |" in text and "| stand still" in text
    assert line["standstill_position_error_cm_median"] > 0  # synthetic starts are away from their targets
    assert (out / "learn.png").stat().st_size > 10_000
    full = json.loads((out / "result.json").read_text())
    curve = full["results"][0]["curve"]
    assert [p["step"] for p in curve] == [0, 2, 4]  # untrained, one intermediate point, the end
    assert curve[0]["position_error_cm_median"] == a["untrained_position_error_cm_median"]


def test_bad_dataset_is_one_line_and_exit_2(tmp_path, capsys):
    learn = _learn()
    assert learn.main(["--size", "tiny", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o"),
                       "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bench/learn.py: error:")


def test_trainer_stops_at_its_time_budget(split_dataset, tmp_path):
    """max_seconds ends a run long before `steps`; paused time (evaluation) is not counted."""
    cfg = TrainConfig(dataset=split_dataset, out=str(tmp_path / "run"), steps=10_000, batch_size=4, model="tiny",
                      device="cpu", checkpoint_every=0, max_seconds=1.0, loss_points=64)
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert 1 <= summary["steps"] < 10_000 and summary["elapsed_s"] >= 1.0
    assert (tmp_path / "run" / "checkpoints").exists() or any((tmp_path / "run").iterdir())
    with pytest.raises(ValueError, match="max_seconds"):
        TrainConfig(dataset=split_dataset, max_seconds=0.0)

    import time

    paused = Trainer(cfg)

    def progress(row):  # a 0.3 s "evaluation" after each of the first steps, booked as paused
        if row["step"] <= 5:
            time.sleep(0.3)
            paused.paused_s += 0.3

    done = paused.run(progress=progress)
    assert done["elapsed_s"] >= 1.0 + 1.5 - 0.05


@pytest.mark.slow
@pytest.mark.ray
def test_generated_tabletop_dataset_end_to_end(tmp_path):
    """The tiny size without --data: `mpigen generate` (real pipeline, local Ray) writes a tabletop
    dataset, the policy trains a few steps, the experts' stored trajectories score 100 % with the
    rollout's judge, and a replay of them through the closed loop scores the same per problem."""
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "learn.py"), "--size", "tiny", "--out", str(out),
                        "--results", str(tmp_path / "r.json"), "--seed", "1"], capture_output=True, text=True,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    line = _last_json(r.stdout)
    for key in POLICY_KEYS:
        assert key in line and f"untrained_{key}" in line
    assert line["train_samples"] == 4 * 8 and line["train_seconds"] > 0 and line["device"].startswith("CPU")
    assert line["expert_success_pct"] == 100.0 and line["test_problems"] >= 1
    data = out / "data-seed1"
    assert (data / "manifest.json").exists()
    # the generation's wall time and load are kept beside the data and reported (also when reused)
    assert line["generate_seconds"] > 0 and len(line["generate_load_start"]) == 3
    assert (out / "generate-seed1.json").exists()

    spec = importlib.util.spec_from_file_location("rollout_tests", Path(__file__).with_name("test_rollout.py"))
    rollout_tests = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rollout_tests)
    stored, _ = rollout_tests._replay_matches_the_stored_scores(str(data), "test")
    assert all(row["success"] for row in stored)


def test_device_report_on_cpu_with_workers(split_dataset, tmp_path, capsys):
    """The GPU size's reporting on a CPU: with DataLoader workers the stream is timed alone and
    workers_needed computed; GPU utilisation and memory read "n/a" without CUDA; --max-steps caps
    the rollouts."""
    learn = _learn()
    code = learn.main(["--size", "tiny", "--data", split_dataset, "--out", str(tmp_path / "o"), "--workers", "1",
                       "--results", str(tmp_path / "r.json"), "--quiet", "--max-steps", "3", "--curve-points", "0"])
    assert code == 0
    text = capsys.readouterr().out
    line = _last_json(text)
    assert line["workers"] == 1 and line["max_rollout_steps"] == 3
    assert line["gpu_util_mean_pct"] == "n/a" and line["peak_gpu_memory_gib"] == "n/a" and line["gpu_util_samples"] == 0
    assert line["loader_samples_per_s_per_process"] > 0
    assert isinstance(line["workers_needed"], int) and line["workers_needed"] >= 1
    assert line["untrained_mean_steps"] <= 3 and line["mean_steps"] <= 3
    assert "GPU utilisation mean n/a (0 samples of %)" in text


def test_generation_record_is_read_back_beside_its_dataset(tmp_path):
    """generate() keeps OUT/generate-seed<seed>.json beside OUT/data-seed<seed>; a later run that
    reuses the data reports that generation's time and load; a dataset made elsewhere has none."""
    learn = _learn()
    (tmp_path / "data-seed3").mkdir()
    rec = {"generate_seconds": 12.5, "generate_load_start": [1.0, 2.0, 3.0], "generate_load_end": [4.0, 5.0, 6.0],
           "command": ["mpigen", "generate"]}
    (tmp_path / "generate-seed3.json").write_text(json.dumps(rec))
    got = learn.generation_record(str(tmp_path / "data-seed3") + "/")
    assert got == {k: rec[k] for k in ("generate_seconds", "generate_load_start", "generate_load_end")}
    assert learn.generation_record(str(tmp_path / "data-seed4")) == {}
    (tmp_path / "mine").mkdir()
    assert learn.generation_record(str(tmp_path / "mine")) == {}
