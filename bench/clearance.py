"""Clearance margin benchmark: success, path length and throughput at margins 0 / 5 / 10 mm.

The same fixed problem set as bench/experts.py (job seed, scene indices, pairs per scene fixed) is
solved by each expert under several verification settings:

- ``sampled``: the old rule (collision checked at 3° joint samples, no certificate, no margin);
- ``certified-<m>``: the motion certificate (robot.collision.certify) with clearance margin m mm,
  the experts' defaults otherwise (Hybrid smoothing certified at its sphere margin; Global: the
  planner rule by retry, ``certify_retry``: a trajectory rejected for env_collision/low_clearance
  is shortcut and smoothed again certified, after a certified AIT* plan when its raw path is not);
- ``verify-only-<m>``: Global without that retry (the default before it: only verification's
  certificate respects the margin);
- ``planner-certified-<m>``: the same, with the Global AIT*/shortcut edges and smoothing certified
  too (``certify_edges``, ``certify_smoothing``) at that margin.

For every setting and scene type: success %, accepted per core-hour (wall and CPU of one process),
EE path length of accepted trajectories, failure modes and the minimum clearance of the accepted
ones (index column min_clearance_m). The machine's load average is recorded next to the figures.

    .venv/bin/python bench/clearance.py --per-type 6 --margins 0,5,10 [--verify-only 5] [--time-limit 60]

``--time-limit`` raises the experts' wall-clock safety cap (both terminate by iteration counts, so
only the cap depends on the machine's load; on a loaded machine it fires and counts as timeout).
``--scene-types`` restricts the run (several processes can share a sweep; ``--merge`` joins their
JSON files).

Writes bench/results/clearance.json and prints a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from _profiling import bench_experts  # bench/ (still on sys.path)

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]


def setting(name: str, expert: str):
    """The expert config of a setting: "sampled", "certified-<mm>" or "planner-certified-<mm>"."""
    from experts.registry import make_config

    cfg = make_config(expert)
    if name == "sampled":
        off = {"global": {"certify_edges": False, "certify_retry": False},
               "hybrid": {"certify_smoothing": False}}[expert]
        return dataclasses.replace(cfg, verify=dataclasses.replace(cfg.verify, certify=False), **off)
    kind, mm = name.rsplit("-", 1)
    cfg = dataclasses.replace(cfg, verify=dataclasses.replace(cfg.verify, clearance_margin_m=float(mm) / 1000.0))
    if kind == "planner-certified" and expert == "global":
        cfg = dataclasses.replace(cfg, certify_edges=True, certify_smoothing=True)
    if kind == "verify-only" and expert == "global":
        cfg = dataclasses.replace(cfg, certify_retry=False)
    return cfg


def with_time_limit(cfg, limit_s: float | None):
    """The config with its wall-clock safety cap at `limit_s` [s] (None: unchanged)."""
    return cfg if limit_s is None else dataclasses.replace(cfg, time_limit_s=max(float(limit_s), cfg.time_limit_s))


def merge(paths: list[str], out: str) -> None:
    """Join the JSON results of several runs (rows concatenated, args and load of each kept)."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    merged = {"runs": [{k: v for k, v in r.items() if k != "rows"} for r in runs],
              "rows": [row for r in runs for row in r["rows"]]}
    Path(out).write_text(json.dumps(merged, indent=1))


def clearances(expert_name: str, config, problems: dict, seed: int) -> dict:
    """min_clearance_m of the accepted trajectories per scene type (solving again is avoided by the
    caller: run_expert's outcomes are not returned, so this wraps the same loop)."""
    from experts.registry import get_expert

    expert = get_expert(expert_name, config)
    if hasattr(expert, "warmup"):
        expert.warmup()
    out = {}
    for scene_type, pairs in problems.items():
        outs, walls, cpus = [], [], []
        for i, pair in enumerate(pairs):
            rng = np.random.default_rng([seed, i])
            t0, c0 = time.perf_counter(), time.process_time()
            fwd, bwd = expert.solve_pair(pair, rng)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            outs += [fwd, bwd]
        out[scene_type] = (outs, walls, cpus)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    parser.add_argument("--per-type", type=int, default=6, help="problem pairs per scene type (2 trajectories each)")
    parser.add_argument("--pairs-per-scene", type=int, default=2)
    parser.add_argument("--margins", default="0,5,10", help="certified margins [mm]")
    parser.add_argument("--no-sampled", action="store_true", help="skip the old sampled setting")
    parser.add_argument("--planner", action="store_true", help="also the planner-certified-<m> settings")
    parser.add_argument("--verify-only", default="", help="margins [mm] for the Global verify-only-<m> settings")
    parser.add_argument("--time-limit", type=float, default=None, help="experts' wall-clock cap [s]")
    parser.add_argument("--scene-types", default="", help="comma-separated subset of the scene types")
    parser.add_argument("--merge", nargs="+", default=None, help="join these result files into --out and exit")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--job-seed", type=int, default=1000)
    parser.add_argument("--out", default=str(_HERE / "results" / "clearance.json"))
    args = parser.parse_args(argv)
    if args.merge:
        merge(args.merge, args.out)
        return 0

    from experts.metrics import is_smooth_paper

    be = bench_experts()
    problems = be.build_problem_set(args.per_type, args.job_seed, args.pairs_per_scene)
    if args.scene_types:
        keep = args.scene_types.split(",")
        problems = {k: v for k, v in problems.items() if k in keep}
    names = ("global", "hybrid") if args.expert == "both" else (args.expert,)
    margins = [m.strip() for m in args.margins.split(",") if m.strip()]
    settings = (([] if args.no_sampled else ["sampled"]) + [f"certified-{m}" for m in margins]
                + ([f"planner-certified-{m}" for m in margins] if args.planner else [])
                + [f"verify-only-{m.strip()}" for m in args.verify_only.split(",") if m.strip()])
    results = {"args": vars(args), "load_avg": os.getloadavg(), "cpu_count": os.cpu_count(),
               "git_commit": be._git_commit(), "rows": []}
    for expert in names:
        for name in settings:
            if expert == "hybrid" and name.startswith(("verify-only", "planner-")):
                continue  # Global-only settings
            runs = clearances(expert, with_time_limit(setting(name, expert), args.time_limit), problems, args.seed)
            for scene_type, (outs, walls, cpus) in runs.items():
                row = be.summarize(outs, walls, is_smooth_paper, cpus)
                mc = np.array([o.metrics.get("min_clearance_m", np.nan) for o in outs if o.accepted], dtype=float)
                mc = mc[np.isfinite(mc)]
                row.update(expert=expert, setting=name, scene_type=scene_type,
                           min_clearance_mm={"min": float(mc.min() * 1000) if mc.size else None,
                                             "median": float(np.median(mc) * 1000) if mc.size else None,
                                             "under_5mm": int((mc < 0.005).sum())},
                           load_avg=os.getloadavg())
                results["rows"].append(row)
                print(f"{expert} {name} {scene_type}: {row['accepted']}/{row['trajectories']} "
                      f"{row['accepted_per_cpu_hour']:.0f}/cpu-h load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    results["load_avg_end"] = os.getloadavg()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    print("| expert | setting | scene | success | accepted / core-h (wall / CPU) | EE path cm | min clearance mm (min / median) | failures |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results["rows"]:
        c = r["min_clearance_mm"]
        fmt = (lambda v: "–" if v is None else f"{v:.1f}")  # noqa: E731
        print(f"| {r['expert']} | {r['setting']} | {r['scene_type']} | {r['success_pct']:.0f} % | "
              f"{r['accepted_per_core_hour']:,.0f} / {r['accepted_per_cpu_hour']:,.0f} | "
              f"{r['ee_path_length_cm'][0]:.0f} ± {r['ee_path_length_cm'][1]:.0f} | {fmt(c['min'])} / {fmt(c['median'])} | "
              f"{', '.join(f'{k} {v}' for k, v in r['failure_modes'].items()) or '–'} |")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # OMPL 1.7.0 crashes in interpreter teardown
