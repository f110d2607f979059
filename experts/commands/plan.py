"""`mpigen plan FILE --expert global|hybrid`: the experts as a planner for problems a user brings.

Each problem of the JSON file (schemas/problem_file.schema.json) is checked (a start or goal
configuration out of limits or in collision is reported as ``start_invalid`` / ``goal_invalid`` and
not planned), solved by the expert under its hard time limit, verified and measured. In-process
for ``--workers 1``; with ``--workers N > 1`` the problems are Ray tasks on a local Ray started on
127.0.0.1 with N CPUs. One failing problem never stops the others. The result file holds, per
problem: status ("solved" or "failed"), error codes, why in words (``reasons``: per code a message;
for ``start_invalid`` / ``goal_invalid`` the joint out of limits, or which checkers report a
collision, of which link with which obstacle, spelled as in the file: ``cuboids[2]``), the 50-step
trajectory, plan and total time and the metrics; a summary table (solved %, median and p95 time,
failure modes) and one ``why`` line per failed problem end the run. Every check uses the problem's
``finger_width``.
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


#: Words for each failure code (start_invalid / goal_invalid get a detailed message instead).
CODE_WORDS = {
    rc.ENV_COLLISION: "the smoothed trajectory touches an obstacle (mesh checkers)",
    rc.SELF_COLLISION: "the smoothed trajectory has the arm touch itself (mesh checkers)",
    rc.JOINT_LIMIT: "the trajectory leaves the joint limits",
    rc.MISS_POSITION: "the final hand position is more than 1 cm from the goal",
    rc.MISS_ORIENTATION: "the final hand orientation is more than 15° from the goal",
    rc.WRONG_VOLUME: "the hand ends outside the goal's volume or inside a negative volume",
    rc.HIGH_JERK: "the trajectory is too jerky (third difference above 0.15 rad)",
    rc.TIMEOUT: "the expert ran out of its time limit",
    rc.NO_IK: "no collision-free inverse kinematics solution of the goal pose was found",
    rc.NO_PLAN: "the planner found no collision-free path within its budget",
    rc.START_INVALID: "the start configuration is out of limits or in collision",
    rc.GOAL_INVALID: "every goal configuration is out of limits or in collision",
}

FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")


def configs_invalid(configs: np.ndarray, obstacles, ensemble=None, screen=None, *, finger_width: float | None = None) -> np.ndarray:
    """bool (K,): configurations (K, 7) out of REAL_JOINT_LIMITS or in collision (ensemble, "any").

    The spheres screen first (exact: sphere-free implies mesh-free, see experts.verify); only the
    configurations they flag go to the mesh ensemble, which is built only then. Checkers built here
    use `finger_width` [m per finger] (default 0.025); given ones must have been built with it.
    """
    from experts.verify import self_screen_checker, within_limits
    from robot.constants import FINGER_WIDTH

    width = FINGER_WIDTH if finger_width is None else finger_width
    configs = np.atleast_2d(np.asarray(configs, dtype=np.float64))
    bad = ~within_limits(configs)
    ok = np.flatnonzero(~bad)
    if ok.size:
        screen = screen if screen is not None else self_screen_checker(obstacles, finger_width=width)
        sub = configs[ok]
        env_flag = np.asarray(screen.env_collision(sub), dtype=bool)
        self_flag = np.asarray(screen.self_collision(sub), dtype=bool)
        if env_flag.any() or self_flag.any():
            if ensemble is None:
                from robot.collision.ensemble import CollisionEnsemble

                ensemble = CollisionEnsemble(obstacles, finger_width=width)
            hit = np.zeros(sub.shape[0], dtype=bool)
            if env_flag.any():
                hit[env_flag] |= np.asarray(ensemble.env_collision(sub[env_flag], mode="any"), dtype=bool)
            if self_flag.any():
                hit[self_flag] |= np.asarray(ensemble.self_collision(sub[self_flag]), dtype=bool)
            bad[ok[hit]] = True
    return bad


def why_invalid(q: np.ndarray, obstacles, finger_width: float, ensemble) -> dict[str, Any]:
    """Why one configuration (7,) [rad] is invalid: its joints out of limits, else the collisions.

    Returns:
        {"message": words, "joints": [...] (1-based joints out of REAL_JOINT_LIMITS, may be empty),
        "checkers": names of the mesh checkers that report a collision, "contacts": [{"kind": "env",
        "link", "obstacle" (as the problem file spells it), "depth_m" (pybullet's, or None)} or
        {"kind": "self", "link", "other_link"}]}.
    """
    from robot.collision.pybullet_checker import obstacle_label
    from robot.constants import LIMIT_TOLERANCE, REAL_JOINT_LIMITS

    q = np.asarray(q, dtype=np.float64).reshape(7)
    lo, hi = REAL_JOINT_LIMITS[:, 0], REAL_JOINT_LIMITS[:, 1]
    out_of = np.flatnonzero((q < lo - LIMIT_TOLERANCE) | (q > hi + LIMIT_TOLERANCE))
    if out_of.size:
        words = [
            f"joint {j + 1} = {q[j]:.4f} rad is {'below' if q[j] < lo[j] else 'above'} its "
            f"{'lower' if q[j] < lo[j] else 'upper'} limit {(lo[j] if q[j] < lo[j] else hi[j]):.4f} rad"
            for j in out_of
        ]
        return {"message": "; ".join(words), "joints": [int(j) + 1 for j in out_of], "checkers": [], "contacts": []}
    env = {"pybullet": ensemble.pybullet.env_contacts(q), "FCL": ensemble.fcl.env_contacts(q)}
    self_ = {"pybullet": ensemble.pybullet.self_contacts(q), "FCL": ensemble.fcl.self_contacts(q)}
    checkers = [name for name in ("pybullet", "FCL") if env[name] or self_[name]]
    contacts: list[dict[str, Any]] = []
    depth = {(link, k): d for link, k, d in env["pybullet"]}
    for link, k in dict.fromkeys([(c[0], c[1]) for c in env["pybullet"]] + env["FCL"]):
        by = [n for n in ("pybullet", "FCL") if (link, k) in {(c[0], c[1]) for c in env[n]}]
        contacts.append({"kind": "env", "link": link, "obstacle": obstacle_label(obstacles, k),
                         "depth_m": depth.get((link, k)), "checkers": by})
    for a, b in dict.fromkeys(self_["pybullet"] + self_["FCL"]):
        by = [n for n in ("pybullet", "FCL") if (a, b) in self_[n]]
        contacts.append({"kind": "self", "link": a, "other_link": b, "checkers": by})
    if not contacts:  # pragma: no cover - the screen and the ensemble flagged it, the per-pair queries must too
        return {"message": "in collision", "joints": [], "checkers": checkers, "contacts": []}
    words = []
    for c in contacts:
        deep = f", {1000 * c['depth_m']:.1f} mm deep" if c.get("depth_m") else ""
        if c["kind"] == "env":
            words.append(f"{c['link']} collides with {c['obstacle']} ({' and '.join(c['checkers'])}{deep})")
        else:
            words.append(f"{c['link']} collides with {c['other_link']} ({' and '.join(c['checkers'])})")
    message = "; ".join(words)
    if all(c["kind"] == "env" and c["link"] in FINGER_LINKS for c in contacts) and finger_width < 0.04:
        message += f"; only the fingers touch, at finger_width {finger_width:g} m: open them if the grasp needs it"
    return {"message": message, "joints": [], "checkers": checkers, "contacts": contacts}


def precheck_reasons(problem) -> tuple[tuple[str, ...], list[dict[str, Any]]]:
    """start_invalid / goal_invalid of a problem (a goal given as configurations: all invalid), each
    with why (see :func:`why_invalid`): ``{"code", "message", "role", ...}``."""
    from experts.verify import finger_width_of, self_screen_checker

    width = finger_width_of(problem)
    screen = self_screen_checker(problem.obstacles, finger_width=width)
    built: dict[str, Any] = {}

    def ensemble():
        if "e" not in built:
            from robot.collision.ensemble import CollisionEnsemble

            built["e"] = CollisionEnsemble(problem.obstacles, finger_width=width)
        return built["e"]

    codes, reasons = [], []
    start = np.asarray(problem.start_config, dtype=np.float64)
    if configs_invalid(start, problem.obstacles, screen=screen, finger_width=width)[0]:
        codes.append(rc.START_INVALID)
        why = why_invalid(start, problem.obstacles, width, ensemble())
        reasons.append({"code": rc.START_INVALID, "role": "start", **why, "message": f"start: {why['message']}"})
    configs = np.asarray(problem.goal_configs).reshape(-1, 7)
    if configs.shape[0] and configs_invalid(configs, problem.obstacles, screen=screen, finger_width=width).all():
        codes.append(rc.GOAL_INVALID)
        why = why_invalid(configs[0], problem.obstacles, width, ensemble())
        head = "goal" if configs.shape[0] == 1 else f"goal: all {configs.shape[0]} configurations invalid; configs[0]"
        reasons.append({"code": rc.GOAL_INVALID, "role": "goal", **why, "message": f"{head}: {why['message']}"})
    return tuple(codes), reasons


def precheck(problem) -> tuple[str, ...]:
    """start_invalid / goal_invalid of a problem (a goal given as configurations: all invalid)."""
    return precheck_reasons(problem)[0]


def why_expert_refused(q: np.ndarray, problem) -> dict[str, Any]:
    """Why an expert calls a configuration invalid that the precheck (limits + meshes) let through:
    its planning checker is the sphere model, which is conservative. Names the links whose spheres
    penetrate, by how much, and the mesh clearance (pybullet) there."""
    from experts.verify import finger_width_of
    from robot.collision.ensemble import CollisionEnsemble
    from robot.collision.spheres import SphereChecker

    width = finger_width_of(problem)
    spheres = SphereChecker(problem.obstacles, finger_width=width)
    q = np.asarray(q, dtype=np.float64).reshape(1, 7)
    d = spheres.sphere_distances(q)[0]
    links = sorted({spheres.model.link_names[i] for i in np.flatnonzero(d < 0)})
    clearance = float(CollisionEnsemble(problem.obstacles, finger_width=width).pybullet.min_distance(q)[0])
    words = (f"the meshes find it free ({1000 * clearance:.1f} mm clearance) but the expert's sphere model does not"
             + (f" ({', '.join(links)} spheres {-1000 * d.min():.1f} mm deep)" if links else " (self collision or margin)")
             + "; move it a few mm away from the obstacle")
    return {"message": words, "sphere_links": links, "mesh_clearance_m": clearance, "checkers": ["spheres"]}


def reasons_for(codes, detailed: list[dict[str, Any]], problem=None) -> list[dict[str, Any]]:
    """One reason per code: the detailed ones of the precheck, else the words of :data:`CODE_WORDS`
    (for a start_invalid / goal_invalid that only the expert found, :func:`why_expert_refused` of
    the start or first goal configuration when `problem` is given)."""
    have = {r["code"] for r in detailed}
    out = list(detailed)
    for c in codes:
        if c in have:
            continue
        configs = None if problem is None else np.asarray(getattr(problem, "goal_configs", np.zeros((0, 7)))).reshape(-1, 7)
        if problem is not None and c == rc.START_INVALID:
            why = why_expert_refused(problem.start_config, problem)
            out.append({"code": c, "role": "start", **why, "message": f"start: {why['message']}"})
        elif problem is not None and c == rc.GOAL_INVALID and configs.shape[0]:
            why = why_expert_refused(configs[0], problem)
            out.append({"code": c, "role": "goal", **why, "message": f"goal: {why['message']}"})
        else:
            out.append({"code": c, "message": CODE_WORDS.get(c, c)})
    return out


def solve_one(problem, expert_name: str, budget: float | None, seed: int, *, config=None) -> dict[str, Any]:
    """Check, solve and verify one problem; the result entry (JSON-ready).

    `config`: the expert's config (an instance or a mapping of field overrides; default: its defaults)."""
    from experts.registry import get_expert, make_config, with_budget

    t0 = time.perf_counter()
    entry: dict[str, Any] = {"name": problem.name, "expert": expert_name}
    detailed: list[dict[str, Any]] = []
    try:
        codes, detailed = precheck_reasons(problem)
        if codes:
            outcome = rc.ExpertOutcome.failure("forward", codes, total_time_s=time.perf_counter() - t0)
        else:
            config = make_config(expert_name, config)
            if budget is not None:
                config = with_budget(config, budget)
            outcome = get_expert(expert_name, config).solve(problem, np.random.default_rng(seed))
    except Exception as exc:  # noqa: BLE001 - a failure of one problem never stops the others
        entry.update(status="error", error_codes=[], error=f"{type(exc).__name__}: {exc}",
                     reasons=[{"code": "error", "message": f"crashed: {type(exc).__name__}: {exc}"}],
                     trajectory=None, plan_time_s=0.0, total_time_s=time.perf_counter() - t0, metrics={})
        return entry
    d = outcome.to_dict()
    entry.update(
        status="solved" if outcome.accepted else "failed",
        error_codes=d["error_codes"],
        reasons=reasons_for(d["error_codes"], detailed, problem),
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
        refs = [task.remote(single_problem_doc(file_doc, i), expert, budget, s) for i, s in enumerate(seeds)]
        return list(ray.get(refs))
    finally:
        if started:
            shutdown_ray(ray)


def single_problem_doc(file_doc: dict, index: int) -> dict:
    """A problem file of problem `index` alone, keeping the file-level keys (finger_width)."""
    return {**{k: v for k, v in file_doc.items() if k != "problems"}, "problems": [file_doc["problems"][index]]}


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
        "why": {e["name"]: [r["message"] for r in e.get("reasons", ())] for e in entries if e["status"] != "solved"},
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
    for name, why in summary.get("why", {}).items():
        lines += [f"why {name}: {w}" for w in why]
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


__all__ = ["add_arguments", "run", "solve_one", "summarize", "precheck", "precheck_reasons", "why_invalid",
           "CODE_WORDS", "ProblemFileError"]
