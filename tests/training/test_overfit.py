"""The policy can memorise a tiny dataset: the training loss falls by at least 10x on CPU.

Uses the reduced-width "tiny" network and reduced clouds for speed (the parameter-count test
covers the paper's network), constant noise off so that the 100 samples are exactly learnable.
"""

from __future__ import annotations

import csv

import numpy as np

from training.trainer import TrainConfig, train


def test_tiny_dataset_is_overfit(one_problem_dataset, tmp_path):
    out = tmp_path / "overfit"
    cfg = TrainConfig(dataset=one_problem_dataset, out=str(out), steps=300, batch_size=8, model="tiny",
                      lr=2e-3, lr_schedule="cosine", noise_std=0.0, cloud_points=(256, 512, 64),
                      loss_points=128, checkpoint_every=0, seed=1)
    train(cfg)
    with open(out / "metrics.csv", newline="") as f:
        loss = np.array([float(r["loss"]) for r in csv.DictReader(f)])
    first, last = loss[:10].mean(), loss[-20:].mean()
    assert first / last >= 10.0, f"loss fell only {first / last:.1f}x ({first:.4g} -> {last:.4g})"
