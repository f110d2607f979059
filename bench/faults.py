"""Fault injection: run the scenarios of issue 12 on small real jobs and count what each loses.

    PYTHONPATH=$PWD python bench/faults.py [--scenes 4] [--only NAME ...] [--out bench/results/faults.json]

Every scenario ends with its recovery step (the `--resume`, `validate --repair`, ... a user would
run) and is compared row by row with an uninterrupted reference run of the same job:
- lost: problem ids of the reference missing from the index (or from a committed shard);
- duplicated: index rows whose problem id appears more than once;
- silently wrong: damage that `mpigen validate` did not report (rows that differ from the
  reference on the planning keys while validate says OK; for corruption scenarios, corrupted
  copies that validate passed).
Target: all zeros. `solver_child_killed` depends on branch `throughput` (worker_crash rows for a
killed solver child); before it lands that scenario may show losses.

Each job: `num_scenes` scenes of round-robin types, the global expert, one pair a scene, one scene a
shard, on an in-process local Ray with 2 CPUs. The JSON result carries the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from core.local_ray import process_cmdline

# run as a script, sys.path[0] is bench/, whose datagen.py would shadow the datagen package
_BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _BENCH]
if os.path.dirname(_BENCH) not in sys.path:
    sys.path.insert(0, os.path.dirname(_BENCH))

KEYS = ["problem_id", "scene_id", "scene_index", "pair_index", "scene_type", "problem_type", "expert",
        "direction", "split", "shard", "scene_row", "seed"]


def _job(scenes: int, seed: int) -> dict:
    return {"num_scenes": scenes, "experts": "global", "seed": seed, "scenes_per_shard": 1,
            "problem_timeout_s": 60.0, "scenes": {"order": "round_robin", "candidates_per_set": 1, "max_pairs": 1},
            "split": {"train": 1.0, "val": 0.0, "test": 0.0}, "ray": {"include_dashboard": False, "num_cpus": 2}}


class Bench:
    def __init__(self, root: Path, scenes: int):
        import yaml

        self.root = root
        self.scenes = scenes
        self.configs = {}
        for seed in (11, 12):
            p = root / f"job{seed}.yaml"
            p.write_text(yaml.safe_dump(_job(scenes, seed)))
            self.configs[seed] = p

    def start(self, out: Path, *extra: str, seed: int = 11) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-m", "mpigen", "generate", "--config", str(self.configs[seed]),
                                 "--out", str(out), "--no-progress", *extra],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def run(self, out: Path, *extra: str, seed: int = 11) -> tuple[int, str]:
        p = self.start(out, *extra, seed=seed)
        o, e = p.communicate(timeout=1200)
        return p.returncode, o + e

    @staticmethod
    def cli(*args: str) -> tuple[int, str]:
        r = subprocess.run([sys.executable, "-m", "mpigen", *args], capture_output=True, text=True, timeout=1200)
        return r.returncode, r.stdout + r.stderr


def _committed(out: Path) -> int:
    try:
        return len(json.loads((out / "manifest.json").read_text())["shards"])
    except (OSError, ValueError, KeyError):
        return 0


def _wait(proc: subprocess.Popen, cond, timeout=600) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc.poll() is not None or time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _descendants(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    kids.setdefault(int(f.read().rsplit(")", 1)[1].split()[1]), []).append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out



def _kill_matching(proc: subprocess.Popen, match, timeout=300) -> int:
    """SIGKILL the first descendants of `proc` whose command line matches; returns how many."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        victims = [p for p in _descendants(proc.pid) if match(process_cmdline(p))]
        if victims:
            for p in victims:
                try:
                    os.kill(p, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            return len(victims)
        time.sleep(0.02)
    return 0


def _rows(out: Path) -> list[dict]:
    from schemas.reader import open_dataset

    try:
        t = open_dataset(out).read_index()
    except Exception:  # noqa: BLE001 - no dataset: everything lost
        return []
    return t.select(KEYS).to_pylist()


def _valid(out: Path) -> bool:
    from datagen.validate import validate_dataset

    try:
        return validate_dataset(out, sample=2).ok
    except Exception:  # noqa: BLE001
        return False


def _score(ref: list[dict], out: Path, note: str = "") -> dict:
    rows = _rows(out)
    ids = [r["problem_id"] for r in rows]
    ref_by_id = {r["problem_id"]: r for r in ref}
    lost = len(set(ref_by_id) - set(ids))
    dup = len(ids) - len(set(ids))
    valid = _valid(out)
    differ = sum(1 for r in rows if r["problem_id"] not in ref_by_id or r != ref_by_id[r["problem_id"]])
    return {"lost": lost, "duplicated": dup, "silently_wrong": differ if valid else 0, "valid": valid,
            "note": note}


# ----------------------------------------------------------------------------- scenarios
def s_driver_killed(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out)
    _wait(p, lambda: _committed(out) >= 1)
    p.kill()
    p.wait()
    code, text = b.run(out, "--resume")
    return _score(ref, out, f"resume rc {code}; {'took over the stale lease' if 'stale writer lease' in text else ''}")


def s_ray_worker_killed(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out)
    n = _kill_matching(p, lambda c: c.startswith(("ray::solve_scenes", "ray::SolverActor")))
    o, e = p.communicate(timeout=1200)
    return _score(ref, out, f"killed {n} worker(s); rc {p.returncode}")


def s_solver_child_killed(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out)
    n = _kill_matching(p, lambda c: "datagen.solver" in c)
    o, e = p.communicate(timeout=1200)
    code, text = b.run(out, "--resume")
    return _score(ref, out, f"killed {n} solver child(ren) during the first scene build; rc {p.returncode}, "
                            f"resume rc {code} (needs branch throughput)")


def s_two_writers(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out)
    _wait(p, lambda: (out / ".mpigen-lease.json").exists())
    code, text = b.run(out)
    p.communicate(timeout=1200)
    return _score(ref, out, f"second writer rc {code}")


def s_two_resumes(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out)
    _wait(p, lambda: _committed(out) >= 1)
    p.kill()
    p.wait()
    a, c = b.start(out, "--resume"), b.start(out, "--resume")
    a.communicate(timeout=1200)
    c.communicate(timeout=1200)
    codes = sorted([a.returncode, c.returncode])
    code, _ = b.run(out, "--resume")  # whichever was refused: the user resumes again
    return _score(ref, out, f"concurrent resumes rc {codes}, final resume rc {code}")


def s_two_seeds(b: Bench, ref, tmp: Path) -> dict:
    out = tmp / "ds"
    p = b.start(out, seed=11)
    _wait(p, lambda: (out / ".mpigen-lease.json").exists())
    code, text = b.run(out, seed=12)
    p.communicate(timeout=1200)
    return _score(ref, out, f"seed 12 run rc {code}")


def _copy_ref(ref_out: Path, tmp: Path) -> Path:
    out = tmp / "ds"
    shutil.copytree(ref_out, out)
    return out


def _traj_chunk(out: Path) -> Path:
    m = json.loads((out / "manifest.json").read_text())
    e = next(e for e in m["shards"] if e["num_trajectories"] > 0)
    return out / e["path"] / "trajectories" / "c" / "0" / "0" / "0"


def s_truncated_chunk_repair(b: Bench, ref, tmp: Path, ref_out: Path) -> dict:
    out = _copy_ref(ref_out, tmp)
    chunk = _traj_chunk(out)
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    code0, _ = b.cli("validate", str(out))
    code, _ = b.cli("validate", str(out), "--repair", "--sample", "2")
    r = _score(ref, out, f"validate rc {code0} (1 = detected), --repair rc {code}")
    r["silently_wrong"] += int(code0 == 0)
    return r


def s_deleted_shard_resume(b: Bench, ref, tmp: Path, ref_out: Path) -> dict:
    out = _copy_ref(ref_out, tmp)
    m = json.loads((out / "manifest.json").read_text())
    shutil.rmtree(out / m["shards"][0]["path"])
    code0, _ = b.cli("validate", str(out))
    code, text = b.run(out, "--resume")
    r = _score(ref, out, f"validate rc {code0}, resume rc {code}")
    r["silently_wrong"] += int(code0 == 0)
    return r


def s_index_bit_flips(b: Bench, ref, tmp: Path, ref_out: Path) -> dict:
    from datagen.validate import validate_dataset

    import numpy as np

    out = _copy_ref(ref_out, tmp)
    path = out / "index.parquet"
    raw = path.read_bytes()
    undetected = 0
    for bit in np.linspace(0, len(raw) * 8 - 1, 61).astype(int):
        bad = bytearray(raw)
        bad[bit // 8] ^= 1 << (bit % 8)
        path.write_bytes(bytes(bad))
        undetected += int(validate_dataset(out, sample=0).ok)
    path.write_bytes(raw)
    return {"lost": 0, "duplicated": 0, "silently_wrong": undetected, "valid": True,
            "note": f"{undetected} of 61 single-bit flips passed validate"}


def s_accepted_flipped(b: Bench, ref, tmp: Path, ref_out: Path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from datagen.validate import validate_dataset

    out = _copy_ref(ref_out, tmp)
    t = pq.read_table(out / "index.parquet")
    n = min(10, t.num_rows)
    acc = t["accepted"].to_pylist()
    acc[:n] = [not v for v in acc[:n]]
    pq.write_table(t.set_column(t.schema.get_field_index("accepted"), "accepted", pa.array(acc)), out / "index.parquet")
    ok = validate_dataset(out, sample=0).ok
    return {"lost": 0, "duplicated": 0, "silently_wrong": n if ok else 0, "valid": ok,
            "note": f"{n} accepted values flipped; validate {'passed' if ok else 'failed'}"}


SCENARIOS = {
    "driver_killed_resume": s_driver_killed,
    "ray_worker_killed": s_ray_worker_killed,
    "solver_child_killed": s_solver_child_killed,
    "two_writers": s_two_writers,
    "two_resumes_at_once": s_two_resumes,
    "seeds_11_and_12_at_once": s_two_seeds,
    "truncated_chunk_repair": s_truncated_chunk_repair,
    "deleted_shard_resume": s_deleted_shard_resume,
    "index_bit_flips": s_index_bit_flips,
    "accepted_values_flipped": s_accepted_flipped,
}
NEEDS_REF_OUT = {"truncated_chunk_repair", "deleted_shard_resume", "index_bit_flips", "accepted_values_flipped"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4, help="scenes per job (one shard each)")
    ap.add_argument("--only", nargs="*", choices=sorted(SCENARIOS), help="run only these scenarios")
    ap.add_argument("--out", default="bench/results/faults.json", help="JSON result file")
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="mpigen-faults-"))
    b = Bench(root, args.scenes)
    t0 = time.monotonic()
    ref_out = root / "reference"
    code, text = b.run(ref_out)
    if code != 0:
        raise SystemExit(f"reference run failed (rc {code}): {text[-2000:]}")
    ref = _rows(ref_out)
    results = {}
    for name in args.only or SCENARIOS:
        tmp = root / name
        tmp.mkdir()
        s0 = time.monotonic()
        fn = SCENARIOS[name]
        r = fn(b, ref, tmp, ref_out) if name in NEEDS_REF_OUT else fn(b, ref, tmp)
        r["seconds"] = round(time.monotonic() - s0, 1)
        results[name] = r
        print(f"{name:28s} lost {r['lost']:3d}  duplicated {r['duplicated']:3d}  silently wrong "
              f"{r['silently_wrong']:3d}   {r['note']}", flush=True)
    print()
    print("| scenario | lost | duplicated | silently wrong | note |")
    print("|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['lost']} | {r['duplicated']} | {r['silently_wrong']} | {r['note']} |")
    doc = {"scenes": args.scenes, "reference_problems": len(ref), "results": results,
           "wall_s": round(time.monotonic() - t0, 1), "loadavg": os.getloadavg(),
           "command": " ".join(["python", "bench/faults.py", *sys.argv[1:]])}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1))
    shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
