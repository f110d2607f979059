"""End to end on an in-process local Ray: every scene type, both experts, then stats and validate,
and the output read back with plain zarr + pyarrow; per-row invariants of every index row (shard
row, re-verification, duration within the limits, metrics, retiming ramps); a corrupted chunk makes
validate fail and name it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import yaml
import zarr

from mpigen.cli import _run

pytestmark = [pytest.mark.ray, pytest.mark.slow]

JOB = {
    "num_scenes": 8, "experts": "both", "seed": 5, "scenes_per_shard": 3, "problem_timeout_s": 60.0,
    "scenes": {"order": "round_robin", "candidates_per_set": 2, "max_pairs": 2},
    "split": {"train": 0.5, "val": 0.25, "test": 0.25},
    "ray": {"include_dashboard": False, "num_cpus": 2},
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    (tmp / "job.yaml").write_text(yaml.safe_dump(JOB))
    out = tmp / "ds"
    r = subprocess.run([sys.executable, "-m", "mpigen", "generate", "--config", str(tmp / "job.yaml"),
                        "--out", str(out), "--summary-json", str(tmp / "summary.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return out, r


def test_summary_json_has_the_counts_first_commit_and_phases(dataset):
    out, _ = dataset
    summary = json.loads((out.parent / "summary.json").read_text())
    index = pq.read_table(out / "index.parquet")
    assert summary["problems"] == index.num_rows and summary["accepted"] == sum(index["accepted"].to_pylist())
    manifest = json.loads((out / "manifest.json").read_text())
    assert summary["shards_written"] == len(manifest["shards"]) > 1
    # first_shard_scenes = 1: each split's first shard holds one scene
    firsts = [e for e in manifest["shards"] if e["id"].endswith("-000000")]
    assert firsts and all(e["num_scenes"] <= 1 for e in firsts) and any(e["num_scenes"] == 1 for e in firsts)
    phases = summary["phases"]
    for name in ("setup_s", "ray_start_s", "scene_build_s", "solve_s", "assemble_s", "write_s", "index_s", "tail_idle_s"):
        assert phases[name] >= 0.0, name
    if "first_actor_ready_s" in phases:
        assert 0.0 <= phases["first_actor_ready_s"] <= phases["all_actors_ready_s"]
    else:  # no actor was ready before the job ended (a loaded machine): the local solver did every task
        assert "all_actors_ready_s" not in phases and summary["local_tasks"] > 0
    assert phases["solve_s"] > 0 and 0 < summary["first_commit_s"] <= summary["wall_s"]


def test_generate_every_scene_type_both_experts(dataset):
    out, r = dataset
    assert "acc%" in r.stdout and "problems" in r.stdout  # ends with the stats table
    assert "problem/s" in r.stderr or "problem" in r.stderr  # the progress bar
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["schema_version"] == 1
    index = pq.read_table(out / "index.parquet")
    rows = index.to_pylist()
    assert {r["scene_type"] for r in rows} == {"tabletop", "cubby", "merged_cubby", "dresser"}
    assert {r["expert"] for r in rows} == {"global", "hybrid"}
    assert len({r["problem_id"] for r in rows}) == len(rows) >= 8 * 2 * 2
    assert any(r["accepted"] for r in rows)
    # plain zarr + pyarrow, shard by shard through the manifest
    for e in manifest["shards"]:
        g = zarr.open_group(str(out / e["path"]), mode="r")
        shard_rows = pq.read_table(out / e["index_path"]).to_pylist()
        assert len(shard_rows) == e["num_problems"]
        traj = g["trajectories"][:]
        assert traj.dtype == np.float32 and traj.shape == (e["num_trajectories"], 50, 7)
        pids = g["problem_id"][:]
        for row in shard_rows:
            assert row["split"] == e["split"] and row["shard"] == e["id"]
            if row["accepted"]:
                assert pids[row["row"]] == row["problem_id"]
                assert g["scene_id"][row["scene_row"]] == row["scene_id"]
            else:
                assert row["row"] == -1 and row["error_codes"]
    # a scene lives in one split only
    split_of = {}
    for r in rows:
        assert split_of.setdefault(r["scene_id"], r["split"]) == r["split"]


def test_every_row_keeps_its_invariants(dataset):
    """Per row, not only any(accepted): every scene type has accepted trajectories of both experts;
    an accepted row points at its shard row, re-verifies with the full ensemble, has a positive
    duration whose velocities and accelerations are within the Panda's limits, metrics that match
    a recomputation from the stored trajectory, and the retiming's ramps (first/last step ≥ 5 % of
    the mean step, not the ≈ 0.4 % of a minimum-jerk bell); a rejected row has codes and no row."""
    from datagen.validate import validate_dataset
    from experts.metrics import trajectory_metrics
    from robot.constants import ACCELERATION_LIMITS, VELOCITY_LIMITS
    from schemas.index import QUALITY_COLUMNS
    from schemas.reader import open_dataset

    out, _ = dataset
    ds = open_dataset(out)
    index = ds.read_index()
    rows = index.to_pylist()
    accepted = [r for r in rows if r["accepted"]]
    for expert in ("global", "hybrid"):
        for scene_type in ("tabletop", "cubby", "merged_cubby", "dresser"):
            assert any(r["expert"] == expert and r["scene_type"] == scene_type for r in accepted), (expert, scene_type)
    first = []
    shards = {e.id: ds.open_shard(e) for e in ds.shards()}
    for r in rows:
        if not r["accepted"]:
            assert r["row"] == -1 and r["error_codes"]
            continue
        assert r["error_codes"] == [] and r["shard"] in shards
        traj = shards[r["shard"]].trajectory(r["row"]).astype(np.float64)
        assert 0 <= r["row"] < shards[r["shard"]].entry.num_trajectories
        assert all(r[c] is not None and np.isfinite(r[c]) for c in QUALITY_COLUMNS), r
        duration = r["duration_s"]
        assert duration > 0
        dt = duration / 49
        assert np.all(np.abs(np.diff(traj, axis=0)) / dt <= VELOCITY_LIMITS * 1.001), r["problem_id"]
        assert np.all(np.abs(np.diff(traj, n=2, axis=0)) / dt**2 <= ACCELERATION_LIMITS * 1.01), r["problem_id"]
        m = trajectory_metrics(traj, None)
        for key in ("ee_path_length_m", "ee_rotation_deg", "ee_rotation_excess_deg", "first_step_ratio",
                    "last_step_ratio", "joint_step_cv", "max_jerk"):
            assert m[key] == pytest.approx(r[key], rel=1e-3, abs=1e-3), (key, r["problem_id"])
        assert r["final_position_error_m"] < 0.01 and r["final_rotation_error_deg"] < 15.0
        assert r["max_jerk"] <= 0.15
        first.append(min(r["first_step_ratio"], r["last_step_ratio"]))
    first = np.array(first)
    assert first.min() > 0.02 and np.mean(first >= 0.05) >= 0.95, first
    # every accepted trajectory re-verifies (verify on a problem rebuilt from the stored arrays)
    report = validate_dataset(str(out), sample=len(accepted))
    assert report.ok, [str(f) for f in report.findings]
    assert report.reverified == len(accepted)


def test_stats_json_and_plot(dataset, tmp_path, capsys):
    out, _ = dataset
    assert _run(["stats", str(out), "--json", "--plot", str(tmp_path / "s.png")]) == 0
    stats = json.loads(capsys.readouterr().out)
    total = next(g for g in stats["groups"] if g["scene_type"] == "all" and g["expert"] == "all")
    index = pq.read_table(out / "index.parquet")
    assert total["problems"] == index.num_rows
    assert total["accepted"] == sum(index["accepted"].to_pylist())
    assert {g["scene_type"] for g in stats["groups"]} == {"tabletop", "cubby", "merged_cubby", "dresser", "all"}
    assert (tmp_path / "s.png").stat().st_size > 10_000
    # the trajectory-quality block per expert x scene type, over the accepted rows
    acc = index.filter(index["accepted"])
    for g in stats["groups"]:
        q = g["quality"]
        sel = acc
        if g["expert"] != "all":
            sel = sel.filter(pc.equal(sel["expert"], g["expert"]))
        if g["scene_type"] != "all":
            sel = sel.filter(pc.equal(sel["scene_type"], g["scene_type"]))
        if not sel.num_rows:
            continue
        dur = sel["duration_s"].to_numpy().astype(float)
        assert q["duration_s"]["n"] == sel.num_rows and q["duration_s"]["mean"] == pytest.approx(dur.mean(), rel=1e-6)
        fsr = sel["first_step_ratio"].to_numpy().astype(float)
        assert q["first_step_ratio"]["median"] == pytest.approx(np.median(fsr), rel=1e-6)
        assert q["first_step_ratio"]["pct_ge_5"] == pytest.approx(100 * np.mean(fsr >= 0.05))
        rot = sel["ee_rotation_deg"].to_numpy().astype(float)
        assert q["rotation_deg"]["pct_over_270"] == pytest.approx(100 * np.mean(rot > 270))
        assert q["joint_step_cv"]["median"] == pytest.approx(np.median(sel["joint_step_cv"].to_numpy().astype(float)), rel=1e-6)
        assert q["rotation_beyond_direct_deg"]["mean"] >= 0


def test_validate_ok_then_corrupt_chunk_named(dataset, tmp_path, capsys):
    out, _ = dataset
    assert _run(["validate", str(out), "--sample", "4"]) == 0
    assert capsys.readouterr().out.strip().endswith("OK")
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    manifest = json.loads((bad / "manifest.json").read_text())
    entry = next(e for e in manifest["shards"] if e["num_trajectories"] > 0)
    chunk = bad / entry["path"] / "trajectories" / "c" / "0" / "0" / "0"
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 3] ^= 0x5A
    chunk.write_bytes(bytes(raw))
    assert _run(["validate", str(bad), "--sample", "0"]) == 1
    text = capsys.readouterr().out
    assert f"FAIL {entry['path']}/trajectories/c/0/0/0: checksum mismatch" in text
    assert f"{entry['path']}/trajectories chunk 0" in text  # and zarr's CRC32C names the chunk
    # a missing shard is named too
    other = next(e for e in manifest["shards"] if e["id"] != entry["id"])
    shutil.rmtree(bad / other["path"])
    assert _run(["validate", str(bad), "--sample", "0"]) == 1
    assert f"{other['path']}: shard {other['id']} is in the manifest but its folder is missing" in capsys.readouterr().out


def test_stored_volumes_match_the_scenes(dataset):
    """Every shard stores the support volumes: cubby / dresser scenes have them, tabletop scenes
    none; each stored trajectory's final hand is inside its goal volume and outside its negatives
    (verify accepted it on exactly that test), and the volumes equal a fresh rebuild of the scene."""
    from datagen.config import JobConfig
    from datagen.solver import SolverState
    from experts.verify import points_in_cuboid
    from robot.kinematics import eef_pose
    from schemas.reader import open_dataset

    out, _ = dataset
    ds = open_dataset(out)
    state = SolverState(JobConfig.from_mapping(ds.job).to_dict())
    with_goal = 0
    for e in ds.shards():
        shard = ds.open_shard(e)
        assert shard.has_volumes
        idx = shard.read_index(columns=["scene_row", "scene_type", "scene_index"]).to_pylist()
        types = {r["scene_row"]: r["scene_type"] for r in idx}
        nvol = shard.read("num_volumes")
        for srow, st in types.items():
            assert (nvol[srow] == 0) == (st == "tabletop"), (e.id, srow, st)
        # one scene per shard rebuilt from its seed: the same volume boxes
        srow, si = idx[0]["scene_row"], idx[0]["scene_index"]
        head, arrays = state.build_scene(si)
        assert arrays["num_volumes"] == nvol[srow]
        np.testing.assert_allclose(shard.read("volume_centers")[srow, :nvol[srow]], arrays["volume_centers"], atol=1e-6)
        vols = shard.volume_arrays()
        traj = shard.read("trajectories")
        for row in range(len(traj)):
            goal, negatives = shard.volumes(row)
            hand = eef_pose(traj[row, -1].astype(np.float64))[:3, 3]
            if goal is not None:
                with_goal += 1
                assert points_in_cuboid(hand, goal)[0]
            assert not any(points_in_cuboid(hand, v)[0] for v in negatives)
            assert int(vols["negative_volumes"][row].sum()) == len(negatives)
    assert with_goal > 0
