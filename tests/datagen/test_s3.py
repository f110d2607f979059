"""An S3 object store end to end, as the paper config writes to `s3://`: generate (killed after its
first commit, then --resume), stats, validate and TrajectoryStream, all over `s3://` against a real
S3-compatible server (moto's ThreadedMotoServer on 127.0.0.1) through s3fs.

The endpoint and the (dummy) credentials reach every process through the environment only
(AWS_ENDPOINT_URL, AWS_ACCESS_KEY_ID, ...), set here for this test: the way a cluster's instance
profile or a MinIO deployment is configured, with nothing in the job config.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from tests.datagen.conftest import kill_after_commits

pytestmark = [pytest.mark.ray, pytest.mark.slow]

s3fs = pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

NUM_SCENES = 4
JOB = {
    "num_scenes": NUM_SCENES, "experts": "global", "seed": 13, "scenes_per_shard": 1, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 1, "max_pairs": 1},
    "split": {"train": 0.5, "val": 0.25, "test": 0.25},
    "ray": {"include_dashboard": False, "num_cpus": 1},
}
BUCKET = "mpigen-test"


@pytest.fixture(scope="module")
def s3_env():
    from tests.datagen.conftest import free_port

    port = free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        fs = s3fs.S3FileSystem(skip_instance_cache=True)
        fs.mkdir(BUCKET)
        yield env
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.stop()


def _fs():
    return s3fs.S3FileSystem(skip_instance_cache=True, use_listings_cache=False)


def _committed(key: str) -> int:
    try:
        return len(json.loads(_fs().cat_file(f"{key}/manifest.json"))["shards"])
    except (FileNotFoundError, OSError, ValueError, KeyError):
        return 0


def _mpigen(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mpigen", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=dict(os.environ))


def test_generate_resume_stats_validate_stream_over_s3(s3_env, tmp_path):
    from schemas.ids import problem_id
    from schemas.reader import open_dataset
    from training import TrajectoryStream

    config = tmp_path / "job.yaml"
    config.write_text(yaml.safe_dump(JOB))
    key = f"{BUCKET}/runs/ds"
    url = f"s3://{key}"
    proc = _mpigen("generate", "--config", str(config), "--out", url, "--no-progress")
    killed_at = kill_after_commits(proc, lambda: _committed(key), timeout=300)
    assert 1 <= killed_at < NUM_SCENES, "the driver finished before it was killed"
    resumed = _mpigen("generate", "--config", str(config), "--out", url, "--no-progress", "--resume")
    output, _ = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, output
    assert f"resuming: {killed_at} of {NUM_SCENES} shards already committed" in output

    ds = open_dataset(url)
    index = ds.read_index().to_pylist()
    ids = [r["problem_id"] for r in index]
    failed = {s for e in ds.shards() for s, _ in e.info["failed_scenes"]}
    assert len(ids) == len(set(ids))
    assert set(ids) == {problem_id(JOB["seed"], i, 0, d, "global") for i in range(NUM_SCENES) if i not in failed
                        for d in ("forward", "backward")}
    assert sorted(i for e in ds.shards() for i in e.info["scene_indices"]) == list(range(NUM_SCENES))

    stats = _mpigen("stats", url, "--json")
    out, _ = stats.communicate(timeout=120)
    assert stats.returncode == 0, out
    report = json.loads(out[out.index("{"):])
    assert report["problems"] == len(ids)
    validate = _mpigen("validate", url, "--sample", "2")
    out, _ = validate.communicate(timeout=300)
    assert validate.returncode == 0, out

    accepted = {r["problem_id"] for r in index if r["accepted"] and r["split"] == "train"}
    assert accepted, "no accepted train trajectory: the stream check would be vacuous"
    stream = TrajectoryStream(url, "train", shuffle_window=1, chunk=8)
    seen = set()
    for item in stream:
        assert item["point_cloud"].shape == (6272, 4)
        seen.add(int(item["problem_id"]))
    assert seen == accepted
