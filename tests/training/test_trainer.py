"""Trainer, checkpoints and the `mpigen train` command on small data (CPU)."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest
import torch

from mpigen.cli import main
from training.checkpoint import flatten_state, load_checkpoint, unflatten_state
from training.trainer import TrainConfig, Trainer, train

SMALL = dict(model="tiny", batch_size=4, cloud_points=(128, 256, 32), loss_points=64)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_train_checkpoints_and_resume(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    summary = train(TrainConfig(dataset=tiny_dataset, out=str(out), steps=4, checkpoint_every=2, **SMALL))
    assert summary["steps"] == 4
    rows = _rows(out / "metrics.csv")
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert all(np.isfinite(float(r["loss"])) for r in rows)
    assert (out / "loss.png").stat().st_size > 1000
    assert json.loads((out / "config.json").read_text())["steps"] == 4
    step, states, meta = load_checkpoint(out)
    assert step == 4 and meta["stream"]["offset"] == 16 and meta["stream"]["epoch"] == 0
    # resume: weights restored exactly, the stream continues where it stopped, metrics extend
    trainer = Trainer(TrainConfig(dataset=tiny_dataset, out=str(out), steps=6, resume=True, **SMALL))
    assert trainer.restore()
    for k, v in trainer.model.state_dict().items():
        assert torch.equal(v, states["model"][k])
    assert trainer.stream.offset == 16
    resumed = trainer.run()
    assert resumed["steps"] == 6
    assert [int(r["step"]) for r in _rows(out / "metrics.csv")] == [1, 2, 3, 4, 5, 6]
    assert load_checkpoint(out)[2]["stream"]["offset"] == 24


def test_resumed_run_sees_the_same_samples(tiny_dataset, tmp_path):
    def order(trainer, steps):
        seen = []
        trainer.train_step = lambda batch: (seen.append(batch["problem_id"].tolist()),
                                            {"loss": 1.0, "point_match": 1.0, "collision": 0.0})[1]
        trainer.config = TrainConfig(**{**trainer.config.to_json(), "loss": trainer.config.loss, "steps": steps,
                                        "cloud_points": tuple(trainer.config.cloud_points)})
        trainer.run()
        return seen

    cfg = dict(dataset=tiny_dataset, checkpoint_every=0, **SMALL)
    full = order(Trainer(TrainConfig(out=str(tmp_path / "a"), steps=5, **cfg)), 5)
    first = order(Trainer(TrainConfig(out=str(tmp_path / "b"), steps=2, **cfg)), 2)
    t = Trainer(TrainConfig(out=str(tmp_path / "b"), steps=5, resume=True, **cfg))
    t.restore()
    rest = order(t, 5)
    assert first + rest == full


def test_checkpoint_state_round_trip():
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.rand(4, 3)).sum().backward()
    opt.step()
    tensors = {}
    spec = flatten_state(opt.state_dict(), "optimizer", tensors)
    json.dumps(spec)  # structure is plain JSON
    back = unflatten_state(json.loads(json.dumps(spec)), tensors)
    opt2 = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), lr=1e-3)
    opt2.load_state_dict(back)
    for k, v in opt.state_dict()["state"][0].items():
        assert torch.equal(torch.as_tensor(v), torch.as_tensor(opt2.state_dict()["state"][0][k]))


def test_config_validation(tiny_dataset):
    with pytest.raises(ValueError, match="unknown model"):
        TrainConfig(dataset=tiny_dataset, model="big")
    with pytest.raises(ValueError, match="steps"):
        TrainConfig(dataset=tiny_dataset, steps=0)
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig(dataset=tiny_dataset, lr_schedule="step")


def test_cli(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["train", tiny_dataset, "--steps", "2", "--batch-size", "2", "--model", "tiny",
                 "--out", str(out), "--device", "cpu", "--quiet"])
    assert code == 0 and (out / "metrics.csv").exists()
    assert "trained 2 steps" in capsys.readouterr().out
    assert main(["train", str(tmp_path / "nothing"), "--steps", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an mpigen dataset" in err
    assert main(["train", tiny_dataset, "--steps", "0", "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    assert not os.path.exists(tmp_path / "bad")


def test_cosine_decays_over_the_time_budget_when_it_binds_first(tiny_dataset, tmp_path):
    """A time-capped run (max_seconds binds long before `steps`) still anneals: its last learning
    rate is near 0 and the rates fall monotonically; with only `steps` the schedule is step-based."""
    cfg = TrainConfig(dataset=tiny_dataset, out=str(tmp_path / "t"), steps=1_000_000, lr=1e-3, lr_schedule="cosine",
                      checkpoint_every=0, max_seconds=2.0, device="cpu", **SMALL)
    trainer = Trainer(cfg)
    summary = trainer.run()
    lrs = [row["lr"] for row in trainer.history]
    assert 3 <= summary["steps"] < 1_000_000
    assert lrs[0] > 0.9e-3 and lrs[-1] < 0.1e-3  # the step-based cosine would still be at ~1e-3
    assert all(b <= a + 1e-12 for a, b in zip(lrs, lrs[1:]))
    steps_only = Trainer(TrainConfig(dataset=tiny_dataset, out=str(tmp_path / "s"), steps=4, lr=1e-3,
                                     lr_schedule="cosine", checkpoint_every=0, device="cpu", **SMALL))
    steps_only.run()
    expected = [1e-3 * 0.5 * (1 + np.cos(np.pi * k / 4)) for k in range(4)]
    assert np.allclose([row["lr"] for row in steps_only.history], expected)
