"""Datagen benchmarks: end-to-end throughput of whole `mpigen generate` jobs (default and paper
configs, 100 to 10,000 problems, time to the first commit, a projection of the 3.27 M job), the
demo mix, storage per trajectory, and a synthetic paper-scale dataset through the real writer.

    .venv/bin/python bench/datagen.py                        # everything, 3.27 M synthetic
    .venv/bin/python bench/datagen.py --num-trajectories 200000 --skip-e2e --skip-jobs
    .venv/bin/python bench/datagen.py --skip-synthetic --skip-e2e --job-sizes 100,1000 --job-configs default,paper
    .venv/bin/python bench/datagen.py --skip-synthetic --skip-jobs --scenes 8 --pairs 2

Jobs (`--job-sizes`, `--job-configs`): each runs `python -m mpigen generate` as a subprocess, the
way a user does, on an in-process local Ray with `--cpus` CPUs: "default" is
`mpigen generate --num-problems N` (the demo job's settings, --job-pairs pairs a scene), "paper"
is `--config configs/paper.yaml --num-problems N` (49 pairs a scene, the paper's mix) written to a
local folder. Measured: wall time of the command, seconds from the command's start to the first
committed shard (polling manifest.json), accepted trajectories per core-hour end to end (wall x
cores) per expert (each expert's share of the wall by its share of the solve time), next to the
experts' own rate on the same problems (accepted / summed solve time, as bench/experts.py counts
it; the solves reuse the checkers the scene's candidates built, so the CPU of building those is
charged back to the experts' side, phase shared_checker_cpu_s: an expert alone builds its own;
"uncharged" shows the ratio without it); the CPU of every process (driver, solver children, each
kind of Ray process: `cpu_s_by_ray_process`); and the 3.27 M job's core-hours and wall time on --nodes x --cores from the measured
per-problem core time. The load average is recorded with every figure: rerun on an idle machine.

The packages are byte-compiled first (`--no-compile` leaves them be), as `make` and a wheel
install do: this machine sets PYTHONDONTWRITEBYTECODE=1, under which an editable install compiles
every module in every process (recorded under machine.PYTHONDONTWRITEBYTECODE).

Results: bench/results/datagen.json (or --results; + a markdown table on stdout). Writes datasets
under --tmp (default /tmp/mpigen-bench) and deletes them unless --keep.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from core.local_ray import process_cmdline

# this file is named like the package it measures: keep bench/ off the import path
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

PAPER_TRAJECTORIES = 3_270_000
PAPER_SCENES = 575_000
PAPER_CORE_HOURS = 21_000


def du(path: Path) -> int:
    """Bytes of file content under path (not block usage)."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def bench_e2e(args, out: Path) -> dict:
    from datagen.config import JobConfig, demo_config
    from datagen.driver import run_job
    from schemas.reader import open_dataset

    base = demo_config().to_dict()
    base.update(num_scenes=args.scenes, output=str(out), scenes_per_shard=4)
    base["scenes"].update(candidates_per_set=max(1, int(np.ceil(np.sqrt(args.pairs)))), max_pairs=args.pairs)
    base["ray"].update(include_dashboard=False, num_cpus=args.cpus)
    cfg = JobConfig.from_mapping(base)
    s = run_job(cfg, progress=False, log=lambda m: None)
    ds = open_dataset(out)
    index = ds.read_index(columns=["accepted", "total_time_s"])
    accepted = int(sum(index["accepted"].to_pylist()))
    cores = args.cpus
    core_h = s.wall_s * cores / 3600.0
    expert_core_h = float(np.nansum(index["total_time_s"].to_numpy(zero_copy_only=False))) / 3600.0
    per_core_h = accepted / core_h if core_h else float("nan")
    per_expert_core_h = accepted / expert_core_h if expert_core_h else float("nan")
    size = du(out)
    return {
        "scenes": args.scenes, "pairs_per_scene": args.pairs, "cores": cores, "problems": index.num_rows,
        "accepted": accepted, "wall_s": s.wall_s,
        "accepted_per_core_hour_wall": per_core_h,
        "accepted_per_expert_core_hour": per_expert_core_h,
        "core_hours_for_3.27M_wall": PAPER_TRAJECTORIES / per_core_h if per_core_h else None,
        "core_hours_for_3.27M_expert": PAPER_TRAJECTORIES / per_expert_core_h if per_expert_core_h else None,
        "wall_hours_3.27M_on_80x32_cores": PAPER_TRAJECTORIES / per_core_h / (80 * 32) if per_core_h else None,
        "bytes_per_trajectory": size / max(1, accepted), "dataset_bytes": size,
    }


PAPER_PROBLEMS = 3_270_000


#: (cmdline marker, kind) of the processes of a local job's Ray (first match wins; see ray_process_kind).
RAY_PROCESS_KINDS = (
    ("gcs_server", "gcs_server"), ("raylet/raylet", "raylet"), ("dashboard/dashboard.py", "dashboard"),
    ("DashboardAgent", "dashboard_agent"), ("dashboard/agent.py", "dashboard_agent"),
    ("RuntimeEnvAgent", "runtime_env_agent"), ("runtime_env/agent", "runtime_env_agent"),
    ("log_monitor.py", "log_monitor"), ("autoscaler/_private/monitor.py", "autoscaler_monitor"),
    ("core.local_ray", "reaper"), ("ray::", "worker"), ("default_worker.py", "worker"),
)


def ray_process_kind(cmdline: str) -> str:
    """Which of a local Ray's processes `cmdline` is (RAY_PROCESS_KINDS; "other" if none)."""
    return next((kind for marker, kind in RAY_PROCESS_KINDS if marker in cmdline), "other")


def _tree_cpu_s(root: int, seen: dict[int, float], kinds: dict[int, str] | None = None,
                ray_kinds: dict[int, str] | None = None) -> None:
    """Update `seen` (pid -> CPU seconds, user + system) with every live process under `root`
    (from /proc; a process that ended since the last call keeps its last reading), `kinds`
    (pid -> "solver" for datagen.solver children and the zygote (datagen.zygote) with its forks, "driver" for `root`, "ray" for the rest) and
    `ray_kinds` (pid -> ray_process_kind of the "ray" ones)."""
    tick = os.sysconf("SC_CLK_TCK")
    parent, cpu = {}, {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(d)] = int(fields[1])
        cpu[int(d)] = (int(fields[11]) + int(fields[12])) / tick
    tree, frontier = {root}, [root]
    while frontier:
        kids = [p for p, pp in parent.items() if pp in frontier and p not in tree]
        tree.update(kids)
        frontier = kids
    for p in tree:
        if p in cpu:
            seen[p] = max(seen.get(p, 0.0), cpu[p])
            if kinds is not None:  # every poll, the last reading wins: a child caught between fork and exec
                cmd = process_cmdline(p)  # shows its parent's command line (or none) for a moment
                if not cmd and p != root:
                    continue
                kinds[p] = "driver" if p == root else "solver" if ("datagen.solver" in cmd or "datagen.zygote" in cmd) else "ray"
                if ray_kinds is not None:
                    if kinds[p] == "ray":
                        ray_kinds[p] = ray_process_kind(cmd)
                    else:
                        ray_kinds.pop(p, None)



def _committed(out: Path) -> int:
    try:
        return len(json.loads((out / "manifest.json").read_text())["shards"])
    except (OSError, ValueError, KeyError):
        return 0


def _run_generate(config: Path, out: Path, summary_path: Path) -> tuple[float, float, dict, dict, dict]:
    """Run `mpigen generate --config CONFIG` as a user does; returns (wall s, s to the first commit,
    {pid: CPU s} of its process tree, {pid: kind}, {pid: Ray process kind} (see _tree_cpu_s))."""
    import subprocess

    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "mpigen", "generate", "--config", str(config), "--no-progress",
                             "--summary-json", str(summary_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first, cpu, kinds, ray_kinds, last_cpu_poll = None, {}, {}, {}, 0.0
    while proc.poll() is None:
        if first is None and _committed(out) >= 1:
            first = time.monotonic() - t0
        if time.monotonic() - last_cpu_poll > 0.5:
            _tree_cpu_s(proc.pid, cpu, kinds, ray_kinds)
            last_cpu_poll = time.monotonic()
        time.sleep(0.05)
    wall = time.monotonic() - t0
    output = proc.stdout.read()
    if proc.returncode != 0:
        raise RuntimeError(f"generate failed (rc {proc.returncode}):\n{output[-3000:]}")
    return wall, wall if first is None else first, cpu, kinds, ray_kinds


def bench_job(args, kind: str, size: int, out: Path) -> dict:
    """One `mpigen generate` job of `size` problems with the `kind` ("default" | "paper") config."""
    import yaml

    from schemas.reader import open_dataset

    repo = Path(__file__).resolve().parent.parent
    if kind == "paper":
        job = yaml.safe_load((repo / "configs" / "paper.yaml").read_text())
    else:
        from datagen.config import demo_config

        job = demo_config().to_dict()
        n = max(1, int(np.ceil(np.sqrt(args.job_pairs))))
        job["scenes"].update(candidates_per_set=n, max_pairs=args.job_pairs)
        job["num_scenes"] = None
    job.update(num_problems=int(size), output=str(out))
    job.setdefault("ray", {}).update(include_dashboard=False, num_cpus=args.cpus)
    if kind != "paper":  # as `mpigen generate --num-problems N` sizes the default config's shards
        from datagen.config import JobConfig, job_scenes_per_shard

        cfg = JobConfig.from_mapping(job)
        job["scenes_per_shard"] = job_scenes_per_shard(cfg.problems_per_scene, cfg.scenes_per_shard)
    out.parent.mkdir(parents=True, exist_ok=True)
    config = out.parent / f"{out.name}.yaml"
    config.write_text(yaml.safe_dump(job))
    summary_path = out.parent / f"{out.name}.summary.json"
    load0 = os.getloadavg()
    wall, first, cpu, kinds, ray_kinds = _run_generate(config, out, summary_path)
    cpu_by_kind = {k: sum(v for p, v in cpu.items() if kinds.get(p) == k) for k in ("driver", "ray", "solver")}
    cpu_by_ray = {}
    for p, k in ray_kinds.items():
        cpu_by_ray[k] = cpu_by_ray.get(k, 0.0) + cpu.get(p, 0.0)
    index = open_dataset(out).read_index(columns=["accepted", "expert", "total_time_s"])
    acc = np.asarray(index["accepted"].to_pylist(), bool)
    expert = np.asarray(index["expert"].to_pylist())
    solve = np.nan_to_num(index["total_time_s"].to_numpy(zero_copy_only=False).astype(float))
    core_h = wall * args.cpus / 3600.0
    cpu_h = sum(cpu.values()) / 3600.0
    phases = json.loads(summary_path.read_text()).get("phases", {}) if summary_path.exists() else {}
    solve_cpu_s = float(phases.get("solve_cpu_s", float("nan")))
    # the experts alone build their scene's checkers; in the job they reuse the candidates' (datagen
    # solver): "own" is charged that build CPU back (shared_checker_cpu_s), so it stays the rate of
    # the experts on their own (bench/experts.py), not one that sharing inflates
    shared_s = float(phases.get("shared_checker_cpu_s", 0.0))
    own_share = (solve.sum() + shared_s) / max(1e-12, solve.sum())
    per_expert = {}
    for e in sorted(set(expert)):
        m = expert == e
        share = solve[m].sum() / max(1e-12, solve.sum())
        e2e = acc[m].sum() / max(1e-12, core_h * share)
        own = acc[m].sum() / max(1e-12, solve[m].sum() * own_share / 3600.0)
        per_expert[e] = {"problems": int(m.sum()), "accepted": int(acc[m].sum()),
                         "accepted_per_core_hour_e2e": float(e2e), "accepted_per_core_hour_experts_own": float(own),
                         "e2e_over_own": float(e2e / own) if own else float("nan"),
                         "accepted_per_cpu_hour_e2e": float(acc[m].sum() / max(1e-12, cpu_h * share))}
    core_s_per_problem = wall * args.cpus / max(1, index.num_rows)
    proj_core_h = PAPER_PROBLEMS * core_s_per_problem / 3600.0
    return {
        "config": kind, "num_problems_requested": int(size), "problems": index.num_rows, "accepted": int(acc.sum()),
        "cores": args.cpus, "wall_s": wall, "first_commit_s": first,
        "accepted_per_core_hour_e2e": float(acc.sum() / core_h),
        "accepted_per_core_hour_experts_own": float(acc.sum() / max(1e-12, solve.sum() * own_share / 3600.0)),
        "solve_share_of_core_time": float(solve.sum() / (wall * args.cpus)),
        "shared_checker_cpu_s": shared_s,
        # CPU time of the whole process tree (driver, Ray, actors, solver children; /proc every 0.5 s):
        # under load, wall x cores counts other users' time, CPU time does not
        "cpu_s": sum(cpu.values()), "accepted_per_cpu_hour_e2e": float(acc.sum() / max(1e-12, cpu_h)),
        # driver (CLI + writer), ray (GCS, raylet, actor workers), solver (the children: warm-up,
        # scene builds, solves); the solver share bounds the experts' share of the job's CPU time
        "cpu_s_by_process": cpu_by_kind, "cpu_s_by_ray_process": cpu_by_ray,
        "ray_processes": {k: sum(1 for v in ray_kinds.values() if v == k) for k in sorted(set(ray_kinds.values()))},
        "solver_cpu_share": cpu_by_kind["solver"] / max(1e-12, sum(cpu.values())),
        # the same comparison in CPU time (load-proof): the experts' own rate = accepted per CPU-hour
        # of the solver children's solves (process_time around each solve_pair, as bench/experts.py
        # counts CPU), e2e = accepted per CPU-hour of the whole process tree; their ratio is the
        # solves' share of all the CPU the job used (idle cores do not count here, they do above)
        "accepted_per_cpu_hour_experts_own": float(acc.sum() / max(1e-12, (solve_cpu_s + shared_s) / 3600.0)),
        "e2e_over_own_cpu": (solve_cpu_s + shared_s) / max(1e-12, sum(cpu.values())),
        "e2e_over_own_cpu_uncharged": solve_cpu_s / max(1e-12, sum(cpu.values())),
        "phases": phases,
        "per_expert": per_expert,
        "projection_3.27M": {"core_hours": proj_core_h, "nodes": args.nodes, "cores_per_node": args.cores,
                             "wall_hours": proj_core_h / (args.nodes * args.cores)},
        "load_avg_before": load0, "load_avg_after": os.getloadavg(),
    }


def bench_synthetic(args, out: Path) -> dict:
    from datagen.stats import dataset_stats
    from schemas.reader import open_dataset
    from schemas.synthetic import synthetic_shard
    from schemas.writer import DatasetWriter

    per_scene = PAPER_TRAJECTORIES / PAPER_SCENES  # ~5.7 trajectories a scene, as in the paper
    accept = args.accept_rate
    problems_per_scene = max(1, int(round(per_scene / accept)))
    scenes_per_shard = max(1, int(args.shard_trajectories / (problems_per_scene * accept)))
    w = DatasetWriter(out, {"synthetic": True, "num_trajectories": args.num_trajectories})
    total = 0
    write_s = gen_s = 0.0
    number = 0
    scene0 = 0
    while total < args.num_trajectories:
        t0 = time.perf_counter()
        data = synthetic_shard(1, number, num_scenes=scenes_per_shard, problems_per_scene=problems_per_scene,
                               accept_rate=accept, first_scene_index=scene0, max_cuboids=30, max_cylinders=6)
        t1 = time.perf_counter()
        w.write_shard(data)
        t2 = time.perf_counter()
        gen_s += t1 - t0
        write_s += t2 - t1
        total += data.num_trajectories
        number += 1
        scene0 += scenes_per_shard
        if number % 20 == 0:
            print(f"  synthetic: {total} trajectories, {number} shards, write {write_s:.0f} s", file=sys.stderr)
    t0 = time.perf_counter()
    w.write_index()
    index_s = time.perf_counter() - t0
    size = du(out)
    t0 = time.perf_counter()
    stats = dataset_stats(str(out))
    stats_s = time.perf_counter() - t0
    ds = open_dataset(out)
    idx = ds.read_index(columns=["shard", "row", "accepted"])
    acc = idx.filter(idx["accepted"])
    rng = np.random.default_rng(0)
    picks = rng.choice(acc.num_rows, size=min(args.reads, acc.num_rows), replace=False)
    shards = acc["shard"].take(picks).to_pylist()
    rows = acc["row"].take(picks).to_pylist()
    fresh, cached = [], []
    handles = {}
    for sid, row in zip(shards, rows):
        t0 = time.perf_counter()
        ds.open_shard(sid).trajectory(row)  # a fresh shard handle: opens the group + array metadata
        fresh.append(time.perf_counter() - t0)
        h = handles.setdefault(sid, ds.open_shard(sid))
        h.array("trajectories")
        t0 = time.perf_counter()
        h.trajectory(row)
        cached.append(time.perf_counter() - t0)
    return {
        "trajectories": total, "index_rows": stats["problems"], "shards": number,
        "scenes": scene0, "trajectories_per_shard": args.shard_trajectories,
        "write_s": write_s, "index_build_s": index_s, "generate_content_s": gen_s,
        "write_trajectories_per_s": total / write_s, "write_MB_per_s": size / write_s / 1e6,
        "dataset_bytes": size, "bytes_per_trajectory": size / total,
        "stats_s": stats_s,
        "read_latency_ms_fresh_handle": {"median": 1e3 * float(np.median(fresh)), "p95": 1e3 * float(np.percentile(fresh, 95))},
        "read_latency_ms_cached_handle": {"median": 1e3 * float(np.median(cached)), "p95": 1e3 * float(np.percentile(cached, 95))},
    }


def markdown(results: dict) -> str:
    lines = []
    if results.get("jobs"):
        lines += ["| job | problems | wall s | first commit s | accepted/core-h e2e (global / hybrid) | "
                  "experts' own (global / hybrid) | e2e / own | 3.27 M: core-h, wall h on N x C | load |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for j in results["jobs"]:
            pe = j["per_expert"]
            g, h = pe.get("global", {}), pe.get("hybrid", {})
            f = lambda d, k: f"{d[k]:,.0f}" if d else "—"  # noqa: E731
            r = lambda d: f"{100 * d['e2e_over_own']:.0f} %" if d else "—"  # noqa: E731
            p = j["projection_3.27M"]
            lines.append(
                f"| {j['config']} {j['num_problems_requested']} | {j['problems']} | {j['wall_s']:.1f} | "
                f"{j['first_commit_s']:.1f} | {f(g, 'accepted_per_core_hour_e2e')} / {f(h, 'accepted_per_core_hour_e2e')} | "
                f"{f(g, 'accepted_per_core_hour_experts_own')} / {f(h, 'accepted_per_core_hour_experts_own')} | "
                f"{r(g)} / {r(h)} | {p['core_hours']:,.0f}, {p['wall_hours']:.1f} h on {p['nodes']} x {p['cores_per_node']} | "
                f"{j['load_avg_before'][0]:.1f} → {j['load_avg_after'][0]:.1f} |")
        lines.append("")
        lines += ["| job | accepted / CPU-hour e2e (all; global / hybrid) | experts' own / CPU-hour | e2e / own (CPU) "
                  "| CPU s | phases (s): ray start, actors ready, scene builds, solves, assemble, write, index, "
                  "tail idle, local solver, shutdown |", "|---|---|---|---|---|---|"]
        for j in results["jobs"]:
            pe, ph = j["per_expert"], j.get("phases", {})
            g, h = pe.get("global", {}), pe.get("hybrid", {})
            c = lambda d: f"{d['accepted_per_cpu_hour_e2e']:,.0f}" if d else "—"  # noqa: E731
            names = ("ray_start_s", "all_actors_ready_s", "scene_build_s", "solve_s", "assemble_s", "write_s",
                     "index_s", "tail_idle_s", "local_solve_s", "shutdown_s")
            own_cpu = j.get("accepted_per_cpu_hour_experts_own", float("nan"))
            bare = j.get("e2e_over_own_cpu_uncharged")
            lines.append(f"| {j['config']} {j['num_problems_requested']} | {j['accepted_per_cpu_hour_e2e']:,.0f}; "
                         f"{c(g)} / {c(h)} | {own_cpu:,.0f} | {100 * j.get('e2e_over_own_cpu', float('nan')):.0f} %"
                         + (f" ({100 * bare:.0f} % uncharged)" if bare is not None else "") + " | "
                         f"{j['cpu_s']:.0f} | "
                         + ", ".join(f"{ph[n]:.1f}" if n in ph else "—" for n in names) + " |")
        lines.append("")
    lines += ["| measurement | value |", "|---|---|"]
    e = results.get("e2e")
    if e:
        lines += [
            f"| demo mix end to end ({e['scenes']} scenes x {e['pairs_per_scene']} pairs, both experts, {e['cores']} cores) | {e['accepted']} / {e['problems']} accepted in {e['wall_s']:.1f} s |",
            f"| accepted trajectories per core-hour (wall x cores) | {e['accepted_per_core_hour_wall']:.0f} |",
            f"| accepted trajectories per expert core-hour (sum of total_time_s) | {e['accepted_per_expert_core_hour']:.0f} |",
            f"| core-hours for 3.27 M (wall-based / expert-time) | {e['core_hours_for_3.27M_wall']:.0f} / {e['core_hours_for_3.27M_expert']:.0f} (paper ≈ {PAPER_CORE_HOURS}) |",
            f"| wall time for 3.27 M on 80 x 32 cores | {e['wall_hours_3.27M_on_80x32_cores']:.1f} h |",
            f"| bytes per stored trajectory, real demo data (incl. scenes, index, manifest) | {e['bytes_per_trajectory']:.0f} B |",
        ]
    s = results.get("synthetic")
    if s:
        lines += [
            f"| synthetic dataset | {s['trajectories']:,} trajectories, {s['index_rows']:,} index rows, {s['shards']} shards |",
            f"| write time (writer only) / index.parquet build | {s['write_s']:.1f} s / {s['index_build_s']:.1f} s |",
            f"| write throughput | {s['write_trajectories_per_s']:.0f} traj/s, {s['write_MB_per_s']:.1f} MB/s |",
            f"| size on disk / bytes per trajectory (random walk, incl. scenes + index) | {s['dataset_bytes'] / 1e9:.2f} GB / {s['bytes_per_trajectory']:.0f} B |",
            f"| `mpigen stats` time | {s['stats_s']:.2f} s |",
            f"| random read of one trajectory, fresh / cached shard handle (median, p95) | {s['read_latency_ms_fresh_handle']['median']:.2f} / {s['read_latency_ms_cached_handle']['median']:.2f} ms (p95 {s['read_latency_ms_fresh_handle']['p95']:.2f} / {s['read_latency_ms_cached_handle']['p95']:.2f}) |",
        ]
    return "\n".join(lines)


#: The packages of pyproject.toml's [tool.setuptools.packages.find] (the Makefile's PACKAGES).
PACKAGES = ("core", "mpigen", "robot", "scenes", "experts", "datagen", "schemas", "training")


def _byte_compile() -> None:
    """Byte-compile the packages (as `make` and a wheel install do): the jobs' processes then
    measure the code, not the compiler (with PYTHONDONTWRITEBYTECODE=1, as here, an editable
    install compiles every module in every process, ≈ 0.1 CPU-s a solver process)."""
    import compileall

    repo = Path(__file__).resolve().parent.parent
    for name in PACKAGES:
        compileall.compile_dir(str(repo / name), quiet=1)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-trajectories", type=int, default=PAPER_TRAJECTORIES)
    p.add_argument("--shard-trajectories", type=int, default=8192, help="trajectories per synthetic shard")
    p.add_argument("--accept-rate", type=float, default=0.75, help="synthetic share of accepted problems")
    p.add_argument("--reads", type=int, default=300, help="random trajectory reads to time")
    p.add_argument("--scenes", type=int, default=8, help="scenes of the end-to-end demo-mix job")
    p.add_argument("--pairs", type=int, default=1, help="pairs per scene of the end-to-end job")
    p.add_argument("--cpus", type=int, default=os.cpu_count() or 1)
    p.add_argument("--job-sizes", default="100,1000", help="problems of the generate jobs ('' = none; 10000 is long)")
    p.add_argument("--job-configs", default="default,paper", help="configs of the generate jobs: default, paper")
    p.add_argument("--job-pairs", type=int, default=1, help="pairs a scene of the default-config jobs")
    p.add_argument("--nodes", type=int, default=80, help="nodes of the 3.27 M projection")
    p.add_argument("--cores", type=int, default=32, help="cores per node of the 3.27 M projection")
    p.add_argument("--skip-jobs", action="store_true")
    p.add_argument("--skip-e2e", action="store_true")
    p.add_argument("--skip-synthetic", action="store_true")
    p.add_argument("--tmp", type=Path, default=Path("/tmp/mpigen-bench"))
    p.add_argument("--keep", action="store_true")
    p.add_argument("--results", type=Path, default=Path(__file__).resolve().parent / "results" / "datagen.json")
    p.add_argument("--no-compile", action="store_true",
                   help="leave the packages as they are (default: byte-compile them first, as a wheel install does)")
    args = p.parse_args()
    if not args.no_compile:
        _byte_compile()
    if args.tmp.exists():
        shutil.rmtree(args.tmp)
    args.tmp.mkdir(parents=True)
    results = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                           "load_avg_at_start": os.getloadavg(),
                           "PYTHONDONTWRITEBYTECODE": os.environ.get("PYTHONDONTWRITEBYTECODE", "")},
               "args": {k: str(v) for k, v in vars(args).items()}}
    if not args.skip_jobs:
        results["jobs"] = []
        for kind in [k for k in args.job_configs.split(",") if k]:
            if kind not in ("default", "paper"):
                p.error(f"--job-configs: valid: default, paper; got {kind!r}")
            for size in [int(x) for x in args.job_sizes.split(",") if x]:
                print(f"job: {kind} config, {size} problems (load {os.getloadavg()[0]:.1f})", file=sys.stderr)
                results["jobs"].append(bench_job(args, kind, size, args.tmp / f"job-{kind}-{size}"))
                shutil.rmtree(args.tmp / f"job-{kind}-{size}", ignore_errors=True)
    if not args.skip_e2e:
        results["e2e"] = bench_e2e(args, args.tmp / "e2e")
    if not args.skip_synthetic:
        results["synthetic"] = bench_synthetic(args, args.tmp / "synthetic")
    results["machine"]["load_avg_at_end"] = os.getloadavg()
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(results, indent=1))
    print(markdown(results))
    print(f"\nresults: {args.results}; load average {results['machine']['load_avg_at_start']} -> "
          f"{results['machine']['load_avg_at_end']}")
    if not args.keep:
        shutil.rmtree(args.tmp, ignore_errors=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)  # a Ray worker may have imported OMPL in this process tree; never risk its teardown


if __name__ == "__main__":
    main()
