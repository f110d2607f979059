"""bench/train.py stays runnable: its GPU command line differs only in --device, so a CPU dry run
with float16 autocast + GradScaler walks the same code path and must print one JSON line."""

from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_bench_train_dry_run(tmp_path):
    out = tmp_path / "train.json"
    cmd = [sys.executable, os.path.join(ROOT, "bench", "train.py"), "--model", "tiny", "--batch-size", "2",
           "--steps", "1", "--warmup", "1", "--amp", "--amp-dtype", "float16", "--threads", "1", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    line = json.loads(done.stdout.splitlines()[0])
    assert line == json.loads(out.read_text())
    assert line["amp"] and line["amp_dtype"] == "float16" and line["grad_scaler"]
    assert line["batch_size"] == 2 and line["median_step_s"] > 0 and line["samples_per_s"] > 0
    if not __import__("torch").cuda.is_available():
        bad = subprocess.run([*cmd[:2], "--device", "cuda", "--steps", "1"], capture_output=True, text=True,
                             timeout=300, cwd=ROOT)
        assert bad.returncode == 2 and "no CUDA device" in bad.stderr
