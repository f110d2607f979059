"""Mixed precision on CPU: ``--amp`` runs the network under bfloat16 autocast (float16 + GradScaler
is the CUDA default and also runs on CPU); one step gives a finite loss close to float32's."""

from __future__ import annotations

import math

import pytest
import torch

from training.checkpoint import load_checkpoint
from training.trainer import TrainConfig, Trainer, amp_dtype

SMALL = dict(model="tiny", batch_size=4, cloud_points=(128, 256, 32), loss_points=64, device="cpu",
             checkpoint_every=0, seed=4)


def _first_conv_dtype(trainer, batch) -> tuple[torch.dtype, torch.Tensor]:
    seen = []
    conv = next(m for m in trainer.model.modules() if isinstance(m, torch.nn.Conv2d))
    handle = conv.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    with torch.no_grad(), torch.autocast("cpu", dtype=trainer.amp_dtype, enabled=trainer.amp):
        out = trainer.model(batch["point_cloud"], batch["configuration"]).float()
    handle.remove()
    return seen[0], out


def test_amp_dtype_choice():
    assert amp_dtype("auto", torch.device("cpu")) == torch.bfloat16
    assert amp_dtype("auto", torch.device("cuda")) == torch.float16
    assert amp_dtype("bfloat16", torch.device("cuda")) == torch.bfloat16
    with pytest.raises(ValueError, match="amp_dtype"):
        TrainConfig(dataset="x", amp_dtype="int8")


@pytest.mark.parametrize("dtype", ["auto", "float16"])
def test_one_amp_step_is_finite_and_close_to_fp32(tiny_dataset, tmp_path, dtype):
    fp32 = Trainer(TrainConfig(dataset=tiny_dataset, out=str(tmp_path / "a"), **SMALL))
    amp = Trainer(TrainConfig(dataset=tiny_dataset, out=str(tmp_path / "b"), amp=True, amp_dtype=dtype, **SMALL))
    want = torch.bfloat16 if dtype == "auto" else torch.float16
    assert amp.amp and amp.amp_dtype == want and amp.scaler.is_enabled() == (want == torch.float16)
    assert not fp32.amp and not fp32.scaler.is_enabled()
    for a, b in zip(fp32.model.parameters(), amp.model.parameters()):
        assert torch.equal(a, b)  # same seed, same initial weights
    fp32.stream.set_epoch(0)
    batch = next(iter(fp32._loader()))
    # the network really runs in reduced precision, and its output stays close to float32's
    got, out_amp = _first_conv_dtype(amp, batch)
    ref_dtype, out_ref = _first_conv_dtype(fp32, batch)
    assert got == want and ref_dtype == torch.float32
    assert float((out_amp - out_ref).norm() / out_ref.norm()) < 0.05
    l32, lamp = fp32.train_step(batch), amp.train_step(batch)
    assert all(math.isfinite(v) for v in lamp.values())
    assert abs(lamp["loss"] - l32["loss"]) <= 0.02 * l32["loss"]
    assert abs(lamp["point_match"] - l32["point_match"]) <= 0.02 * l32["point_match"]
    # the optimiser stepped in both (float16: unless the scaler skipped an overflow, which it must not here)
    changed = [not torch.equal(a, b) for a, b in zip(fp32.model.parameters(), amp.model.parameters())]
    assert any(changed)
    moved = max(float((p - q).detach().abs().max()) for p, q in zip(amp.model.parameters(), fp32.model.parameters()))
    assert moved < 10 * fp32.config.lr  # both took one Adam step of size ~lr from the same point
    if amp.scaler.is_enabled():  # the scaler's state is checkpointed (JSON) and restored
        amp.step = 1
        amp.save()
        _, _, meta = load_checkpoint(tmp_path / "b")
        assert meta["scaler"]["scale"] == amp.scaler.get_scale()
        again = Trainer(TrainConfig(dataset=tiny_dataset, out=str(tmp_path / "b"), amp=True, amp_dtype=dtype, **SMALL))
        assert again.restore() and again.scaler.get_scale() == amp.scaler.get_scale()
