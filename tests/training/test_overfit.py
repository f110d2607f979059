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


def _final_errors_cm(dataset, model, problems, sampler, max_steps):
    from training.rollout import RolloutConfig, evaluate_split

    rows, _ = evaluate_split(dataset, "train", model, problems=problems, config=RolloutConfig(max_steps=max_steps),
                             sampler=sampler, seed=0)
    return np.array([100.0 * r["position_error_m"] for r in rows])


def test_overfit_policy_reaches_its_targets_in_closed_loop(tmp_path):
    """Trained on two constant-speed trajectories (no input noise), the policy rolled out closed-loop
    from their starts ends within 3 cm of both targets, far closer than standing still (~37 cm) or
    the untrained network: the training target (normalised q_{t+1} − q_t), the normalisation, the
    clouds and the rollout's step (unnormalise(clamp(normalise(q) + δ))) agree. A sign, scale or
    limit error in any of them leaves the rollout tens of centimetres away.

    The profile matters: the same budget on minimum-jerk (rest-to-rest) trajectories leaves one
    problem stuck near its start (the first expert step is 0.4 % of the mean step), which is why the
    smoke benchmark's minimum-jerk data taught a policy little beyond standing still
    (docs/benchmarks.md, *Learning outcome*)."""
    import dataclasses

    from training.pointcloud import PointCloudSampler
    from training.rollout import evaluate_split, load_split_problems
    from training.synthetic import write_synthetic_dataset
    from training.trainer import Trainer

    ds = write_synthetic_dataset(tmp_path / "ds", shards=1, scenes_per_shard=1, problems_per_scene=2, seed=5,
                                 max_cuboids=3, max_cylinders=1, profile="linear")
    cloud = (256, 512, 64)
    cfg = TrainConfig(dataset=ds, out=str(tmp_path / "run"), steps=300, batch_size=8, model="tiny", lr=2e-3,
                      lr_schedule="cosine", noise_std=0.0, cloud_points=cloud, loss_points=128, checkpoint_every=0,
                      seed=1, device="cpu")
    trainer = Trainer(cfg)
    problems = load_split_problems(ds, "train")
    sampler = PointCloudSampler(*cloud)
    untrained = _final_errors_cm(ds, trainer.model, problems, sampler, 80)
    trainer.run()
    trained = _final_errors_cm(ds, trainer.model, problems, sampler, 80)
    still_problems = [dataclasses.replace(p, trajectories=p.trajectories[:, :1]) for p in problems]
    still = np.array([100.0 * r["position_error_m"] for r in evaluate_split(ds, "train", problems=still_problems)[0]])
    assert still.min() > 20.0, still  # the starts are far from the targets
    assert trained.max() < 3.0, (trained, untrained, still)
    assert untrained.min() > 10.0 * trained.max(), (trained, untrained)
