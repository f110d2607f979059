"""`mpigen plan FILE --expert global|hybrid`: the experts as a planner for problems a user brings.

Each problem of the JSON file (schemas/problem_file.schema.json) is checked (a start or goal
configuration out of limits or in collision is reported as ``start_invalid`` / ``goal_invalid`` and
not planned), solved by the expert under its hard time limit, verified and measured. In-process
for ``--workers 1``; with ``--workers N > 1`` the problems are Ray tasks on a local Ray started on
127.0.0.1 with N CPUs. One failing problem never stops the others. The result file holds, per
problem: status ("solved" or "failed"), error codes, the 50-step trajectory, plan and total time
and the metrics; a summary table (solved %, median and p95 time, failure modes) ends the run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from experts import result as rc
from experts.exceptions import ProblemFileError
from core.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from experts.registry import expert_names

    parser.add_argument("file", metavar="FILE", help="JSON problem file (see schemas/SCHEMA.md)")
    parser.add_argument("--expert", required=True, help=f"expert: {' | '.join(expert_names())}")
    parser.add_argument("--budget", type=float, default=None, metavar="S", help="planner budget per problem [s]")
    parser.add_argument("--out", default=None, metavar="RESULT.json", help="write the results here")
    parser.add_argument("--render", default=None, metavar="DIR", help="write a PNG per problem into DIR")
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="parallel workers (Ray when > 1)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the problems' random streams")


def configs_invalid(configs: np.ndarray, obstacles, ensemble=None, screen=None) -> np.ndarray:
    """bool (K,): configurations (K, 7) out of REAL_JOINT_LIMITS or in collision (ensemble, "any").

    The spheres screen first (exact: sphere-free implies mesh-free, see experts.verify); only the
    configurations they flag go to the mesh ensemble, which is built only then.
    """
    from experts.verify import self_screen_checker, within_limits

    configs = np.atleast_2d(np.asarray(configs, dtype=np.float64))
    bad = ~within_limits(configs)
    ok = np.flatnonzero(~bad)
    if ok.size:
        screen = screen if screen is not None else self_screen_checker(obstacles)
        sub = configs[ok]
        env_flag = np.asarray(screen.env_collision(sub), dtype=bool)
        self_flag = np.asarray(screen.self_collision(sub), dtype=bool)
        if env_flag.any() or self_flag.any():
            if ensemble is None:
                from robot.collision.ensemble import CollisionEnsemble

                ensemble = CollisionEnsemble(obstacles)
            hit = np.zeros(sub.shape[0], dtype=bool)
            if env_flag.any():
                hit[env_flag] |= np.asarray(ensemble.env_collision(sub[env_flag], mode="any"), dtype=bool)
            if self_flag.any():
                hit[self_flag] |= np.asarray(ensemble.self_collision(sub[self_flag]), dtype=bool)
            bad[ok[hit]] = True
    return bad


def precheck(problem) -> tuple[str, ...]:
    """start_invalid / goal_invalid of a problem (a goal given as configurations: all invalid)."""
    from experts.verify import self_screen_checker

    screen = self_screen_checker(problem.obstacles)
    codes = []
    if configs_invalid(problem.start_config, problem.obstacles, screen=screen)[0]:
        codes.append(rc.START_INVALID)
    configs = np.asarray(problem.goal_configs).reshape(-1, 7)
    if configs.shape[0] and configs_invalid(configs, problem.obstacles, screen=screen).all():
        codes.append(rc.GOAL_INVALID)
    return tuple(codes)


def solve_one(problem, expert_name: str, budget: float | None, seed: int) -> dict[str, Any]:
    """Check, solve and verify one problem; the result entry (JSON-ready)."""
    from experts.registry import get_expert, make_config, with_budget

    t0 = time.perf_counter()
    entry: dict[str, Any] = {"name": problem.name, "expert": expert_name}
    try:
        codes = precheck(problem)
        if codes:
            outcome = rc.ExpertOutcome.failure("forward", codes, total_time_s=time.perf_counter() - t0)
        else:
            config = make_config(expert_name)
            if budget is not None:
                config = with_budget(config, budget)
            outcome = get_expert(expert_name, config).solve(problem, np.random.default_rng(seed))
    except Exception as exc:  # noqa: BLE001 - a failure of one problem never stops the others
        entry.update(status="error", error_codes=[], error=f"{type(exc).__name__}: {exc}",
                     trajectory=None, plan_time_s=0.0, total_time_s=time.perf_counter() - t0, metrics={})
        return entry
    d = outcome.to_dict()
    entry.update(
        status="solved" if outcome.accepted else "failed",
        error_codes=d["error_codes"],
        trajectory=d["trajectory"],
        plan_time_s=d["plan_time_s"],
        total_time_s=d["total_time_s"],
        metrics=d["metrics"],
        target_pose=d["target_pose"],  # the target reached (symmetric grasps: T or T·Rz(π)), xyz + wxyz
    )
    return entry


def _problem_seeds(seed: int, n: int) -> list[int]:
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def _solve_ray(file_doc: dict, expert: str, budget, seeds: list[int], workers: int) -> list[dict]:
    """Each problem as a Ray task on a local cluster (127.0.0.1, `workers` CPUs)."""
    import ray

    from core.local_ray import shutdown_ray, start_local_ray

    started = False
    if not ray.is_initialized():  # our own cluster on 127.0.0.1, never one already running here
        start_local_ray(ray, num_cpus=workers, configure_logging=False)
        started = True
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        refs = [task.remote({"problems": [p]}, expert, budget, s) for p, s in zip(file_doc["problems"], seeds)]
        return list(ray.get(refs))
    finally:
        if started:
            shutdown_ray(ray)


def _ray_task(doc: dict, expert: str, budget, seed: int) -> dict:
    from experts.problem_file import parse_problems

    return solve_one(parse_problems(doc)[0], expert, budget, seed)


def summarize(entries: list[dict]) -> dict[str, Any]:
    """Solved %, median / p95 total time [s] and failure modes of result entries."""
    n = len(entries)
    solved = sum(e["status"] == "solved" for e in entries)
    times = np.array([e["total_time_s"] for e in entries], dtype=np.float64)
    modes = Counter(c for e in entries for c in e["error_codes"])
    errors = sum(e["status"] == "error" for e in entries)
    return {
        "problems": n,
        "solved": solved,
        "solved_pct": 100.0 * solved / n if n else 0.0,
        "median_time_s": float(np.median(times)) if n else float("nan"),
        "p95_time_s": float(np.percentile(times, 95)) if n else float("nan"),
        "failure_modes": dict(sorted(modes.items())),
        "errors": errors,
    }


def format_table(summary: dict[str, Any], entries: list[dict]) -> str:
    lines = ["| problem | status | codes | total s | pos err cm | rot err ° |", "|---|---|---|---|---|---|"]
    for e in entries:
        m = e.get("metrics") or {}
        pe, re_ = m.get("final_position_error_m"), m.get("final_rotation_error_deg")
        lines.append(
            f"| {e['name']} | {e['status']} | {' '.join(e['error_codes']) or '-'} | {e['total_time_s']:.2f} | "
            f"{'-' if pe is None else f'{100 * pe:.2f}'} | {'-' if re_ is None else f'{re_:.2f}'} |"
        )
    modes = ", ".join(f"{k} {v}" for k, v in summary["failure_modes"].items()) or "none"
    lines += [
        "",
        f"solved {summary['solved']}/{summary['problems']} ({summary['solved_pct']:.1f} %), "
        f"time median {summary['median_time_s']:.2f} s, p95 {summary['p95_time_s']:.2f} s; failure modes: {modes}"
        + (f"; {summary['errors']} crashed" if summary["errors"] else ""),
    ]
    return "\n".join(lines)


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)[:100] or "problem"


#: Upper bounds of `mpigen plan`'s numbers (docs/api/cli.md).
MAX_BUDGET_S = 3600.0
MAX_WORKERS = 1024
MAX_SEED = 2**63 - 1


def _check_output_file(flag: str, value: str) -> None:
    """A file we will write: not a folder, in an existing writable folder."""
    p = Path(value)
    if p.is_dir():
        raise UsageError(f"{flag} {value!r} is a folder; give a file name, e.g. {value.rstrip('/')}/result.json")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise UsageError(f"{flag} {value!r}: folder {str(parent)!r} does not exist; create it first")
    if not parent.is_dir():
        raise UsageError(f"{flag} {value!r}: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UsageError(f"{flag} {value!r} is not writable")


def _check_output_dir(flag: str, value: str) -> None:
    """A folder we will create (with its parents) and fill: not a file, nor under one; writable."""
    p = Path(value)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {value!r} is a file; give a folder for the PNGs")
    q = p
    while not q.exists():
        if q.parent == q:
            break
        q = q.parent
    if q.exists() and not q.is_dir():
        raise UsageError(f"{flag} {value!r} is under {str(q)!r}, which is a file")
    if q.exists() and not os.access(q, os.W_OK):
        raise UsageError(f"{flag} {value!r} is not writable ({str(q)!r})")


def check_arguments(args: argparse.Namespace) -> None:
    """Every flag of `mpigen plan` checked before anything is planned or written (UsageError)."""
    from experts.registry import expert_names

    if args.expert not in expert_names():
        raise UsageError(f"--expert must be one of {', '.join(expert_names())}, got {args.expert!r}")
    if args.budget is not None and not (math.isfinite(args.budget) and 0 < args.budget <= MAX_BUDGET_S):
        raise UsageError(f"--budget must be a finite number of seconds in (0, {MAX_BUDGET_S:g}], got {args.budget!r}")
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(f"--workers must be in 1..{MAX_WORKERS}, got {args.workers!r}")
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must be in 0..2**63-1, got {args.seed!r}")
    if args.out is not None:
        _check_output_file("--out", args.out)
    if args.render is not None:
        _check_output_dir("--render", args.render)


def run(args: argparse.Namespace) -> int:
    from experts.problem_file import load_problems
    from experts.registry import make_config, with_budget

    check_arguments(args)
    config = make_config(args.expert)  # fails early on an unbuildable expert
    if args.budget is not None:
        with_budget(config, args.budget)
    problems = load_problems(args.file)  # ProblemFileError (UsageError) on a malformed file
    seeds = _problem_seeds(args.seed, len(problems))
    if args.workers > 1 and len(problems) > 1:
        doc = json.loads(Path(args.file).read_text())
        entries = _solve_ray(doc, args.expert, args.budget, seeds, min(args.workers, len(problems)))
    else:
        entries = [solve_one(p, args.expert, args.budget, s) for p, s in zip(problems, seeds)]
    summary = summarize(entries)
    if args.render:
        from experts.commands.plan_render import render_problem

        out_dir = Path(args.render)
        out_dir.mkdir(parents=True, exist_ok=True)
        for p, e in zip(problems, entries):
            traj = None if e["trajectory"] is None else np.asarray(e["trajectory"])
            title = f"{p.name}: {e['status']} {' '.join(e['error_codes'])}"
            render_problem(out_dir / f"{_safe_name(p.name)}.png", p, traj, title)
    if args.out:
        Path(args.out).write_text(json.dumps({"expert": args.expert, "budget_s": args.budget, "seed": args.seed,
                                              "summary": summary, "problems": entries}, indent=1))
    print(format_table(summary, entries))
    sys.stdout.flush()
    return 0


__all__ = ["add_arguments", "run", "solve_one", "summarize", "precheck", "ProblemFileError"]
