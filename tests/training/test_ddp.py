"""Real multi-process DDP on CPU: 2 gloo ranks on 127.0.0.1 train the tiny policy.

Checked: each rank trains on its own blocks of the epoch (disjoint; over a run and its resumed
continuation every sample exactly once, in the order training.sampling prescribes), DDP keeps the
parameters bit-identical on both ranks, only rank 0 writes metrics/checkpoints/plots, and
``mpigen train --nproc 2`` runs the same path from the command line.

The ranks are forked (launch's CPU default), so the write spies installed here with monkeypatch
are inherited by the workers; they record the rank and call the real functions.
"""

from __future__ import annotations

import csv
import os

import pytest
import torch

from mpigen.cli import main
from training import trainer as trainer_module
from training.checkpoint import load_checkpoint
from training.distributed import launch, parameter_digest
from training.model import MotionPolicyNetwork, policy_config
from training.stream import TrajectoryStream
from training.trainer import TrainConfig

# one_problem_dataset: 2 trajectories x 50 timesteps = 100 samples = 10 rounds of 2 ranks x 5
BATCH, CLOUD = 5, (128, 256, 32)
SMALL = dict(model="tiny", batch_size=BATCH, cloud_points=CLOUD, loss_points=64, device="cpu", seed=2)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _expected_order(dataset: str, rank: int) -> list[tuple[int, int]]:
    """(problem_id, timestep) of every sample rank ``rank`` of 2 should train on in epoch 0."""
    stream = TrajectoryStream(dataset, batch_size=BATCH, seed=2, rank=rank, world_size=2, drop_last=True,
                              batched=True, num_robot_points=8, num_obstacle_points=8, num_target_points=8)
    stream.set_epoch(0)
    return [(p, t) for b in stream for p, t in zip(b["problem_id"].tolist(), b["timestep"].tolist())]


def _spy_writes(monkeypatch, log):
    """Record the rank of every metrics/checkpoint/plot write (the real functions still run)."""

    def spy(name, real):
        def wrapper(*args, **kwargs):
            rank = torch.distributed.get_rank() if torch.distributed.is_initialized() else -1
            with open(log, "a") as f:
                f.write(f"{name} {rank}\n")
            return real(*args, **kwargs)

        monkeypatch.setattr(trainer_module, name, wrapper)

    for name in ("save_checkpoint", "plot_metrics", "_MetricsWriter"):
        spy(name, getattr(trainer_module, name))


def test_ddp_two_ranks_then_resume(one_problem_dataset, tmp_path, monkeypatch):
    out, log = tmp_path / "run", tmp_path / "writes.log"
    _spy_writes(monkeypatch, log)
    expected = [_expected_order(one_problem_dataset, r) for r in range(2)]
    assert set(expected[0]).isdisjoint(expected[1]) and len(expected[0]) == len(expected[1]) == 50

    # --- run A: 4 steps on 2 ranks, checkpoints at 2 and 4
    cfg = TrainConfig(dataset=one_problem_dataset, out=str(out), steps=4, checkpoint_every=2, **SMALL)
    a = launch(cfg, 2, record_samples=True, report_dir=tmp_path / "reports-a")
    assert a["world_size"] == 2 and a["steps"] == 4
    seen_a = [[tuple(s) for s in r["samples"]] for r in a["reports"]]
    for rank in range(2):
        assert seen_a[rank] == expected[rank][: 4 * BATCH]  # its own blocks, in order
    assert set(seen_a[0]).isdisjoint(seen_a[1])
    # gradients synchronised: identical parameters on both ranks, changed by training, and equal
    # to what rank 0 checkpointed
    digests = {r["parameters_sha256"] for r in a["reports"]}
    assert len(digests) == 1
    torch.manual_seed(SMALL["seed"])
    model = MotionPolicyNetwork(policy_config("tiny"))
    assert parameter_digest(model) not in digests
    step, states, meta = load_checkpoint(out)
    model.load_state_dict(states["model"])
    assert step == 4 and parameter_digest(model) in digests
    assert meta["world_size"] == 2 and meta["stream"] == {"epoch": 0, "offset": 40, "seed": 2, "num_samples": 100}
    # rank 0 alone wrote: one metrics writer, checkpoints and plots at steps 2 and 4, all by rank 0
    writes = log.read_text().split()
    assert sorted(zip(writes[::2], writes[1::2])) == sorted(
        [("_MetricsWriter", "0")] + [("save_checkpoint", "0"), ("plot_metrics", "0")] * 2)
    assert [int(r["step"]) for r in _rows(out / "metrics.csv")] == [1, 2, 3, 4]
    assert sorted(os.listdir(out / "checkpoints")) == [
        "latest.json", "step-00000002.json", "step-00000002.npz", "step-00000004.json", "step-00000004.npz"]

    # --- run B: resume on 2 ranks (2 DataLoader workers each) to the end of the epoch (step 10)
    cfg_b = TrainConfig(dataset=one_problem_dataset, out=str(out), steps=10, checkpoint_every=0, resume=True,
                        workers=2, **SMALL)
    b = launch(cfg_b, 2, record_samples=True, report_dir=tmp_path / "reports-b")
    seen_b = [[tuple(s) for s in r["samples"]] for r in b["reports"]]
    for rank in range(2):
        assert seen_b[rank] == expected[rank][4 * BATCH :]  # continues exactly where A stopped
    everything = seen_a[0] + seen_a[1] + seen_b[0] + seen_b[1]
    assert len(everything) == len(set(everything)) == 100  # the epoch, exactly once
    assert len({r["parameters_sha256"] for r in b["reports"]}) == 1
    assert [int(r["step"]) for r in _rows(out / "metrics.csv")] == list(range(1, 11))
    step, _, meta = load_checkpoint(out)
    assert step == 10 and meta["stream"]["epoch"] == 1 and meta["stream"]["offset"] == 0


def test_cli_nproc(one_problem_dataset, tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(["train", one_problem_dataset, "--nproc", "2", "--steps", "2", "--batch-size", "2",
                 "--model", "tiny", "--device", "cpu", "--out", str(out), "--quiet"])
    assert code == 0
    assert "trained 2 steps (epoch 0) on 2 processes" in capsys.readouterr().out
    assert [int(r["step"]) for r in _rows(out / "metrics.csv")] == [1, 2]
    assert load_checkpoint(out)[2]["world_size"] == 2
    assert main(["train", one_problem_dataset, "--nproc", "0", "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    assert "--nproc must be >= 1" in capsys.readouterr().err


def test_launch_rejects_bad_arguments(one_problem_dataset, tmp_path):
    cfg = TrainConfig(dataset=one_problem_dataset, out=str(tmp_path / "x"), steps=1, **SMALL)
    with pytest.raises(ValueError, match="nproc"):
        launch(cfg, 0)
    with pytest.raises(ValueError, match="start_method"):
        launch(cfg, 2, start_method="forkserver")
