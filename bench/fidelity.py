"""Fidelity of the expert data to the MπNets reference: the targets of issue 14 on the paper mix.

On a held-out job seed (424242 by default, never used by tests or other benches) scenes are drawn
from the paper's problem mix (configs/paper.yaml: scenes.config.ProblemMix and the paper job's
expert configs), a few start/target pairs per scene, and both experts solve every pair (forward
and backward, as datagen does) until each expert has attempted `--trajectories` directions.
Per expert, over the accepted trajectories:

- EE path length [cm] and hand rotation travelled [deg], mean ± sd (paper: Global 61 ± 39 cm /
  113 ± 55°, Hybrid 57 ± 31 cm / 95 ± 52°), rotation beyond the direct start→end rotation, % of
  trajectories turning the hand more than 270°;
- first-step ratio (first joint step ÷ mean step; likewise the last): median and % ≥ 5 %;
  coefficient of variation of the joint step lengths; duration [s]; max jerk (p95) and the share
  of attempts rejected for high_jerk;
- the paper's smooth % (both SPARC < −1.6, the paper's inverted rule: experts/metrics.py), over all
  accepted and on cubby, next to the paper's figures (Hybrid 99.22, Global 56.86 on cubby);
- success per scene type (accepted / attempted directions) and accepted trajectories per core-hour
  (accepted / summed process CPU time of the solves; also per wall-hour of the solves, one process),
  in all and per scene type; the CPU share of the costliest 1 % and 5 % of the directions (the
  tail that a few pairs a type, as in bench/experts.py, do not meet).

EE path and hand rotation are measured twice: with our metrics (robot.kinematics) and with an
independent pybullet forward kinematics of pybullet_data's panda.urdf (panda_link8 · 0.1 m along z
· yaw 3π/4 = right_gripper), as the issue measured them; the JSON keeps both and their largest
difference.

    .venv/bin/python bench/fidelity.py                         # 200 directions per expert
    .venv/bin/python bench/fidelity.py --trajectories 40       # fewer (a loaded machine)
    .venv/bin/python bench/fidelity.py --retiming min_jerk     # the old retiming, for comparison
    .venv/bin/python bench/fidelity.py --expert hybrid --clearance-margin 0.005  # one expert, a 5 mm margin

Writes bench/results/fidelity.json (or --out; `--records FILE` adds every attempt with its metrics
as JSON lines) and prints a markdown table. Single process; the
load average is recorded next to every figure (the throughput figure needs an idle core).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

# This file sits beside bench/experts.py: drop bench/ from sys.path so imports find the packages.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

REPO = _HERE.parent
SCENE_TYPES = ("tabletop", "cubby", "merged_cubby", "dresser")
EXPERTS = ("global", "hybrid")
PAPER = {  # MπNets Table 3 / appendix C
    "global": {"ee_path_length_cm": (61.0, 39.0), "ee_rotation_deg": (113.0, 55.0), "smooth_pct_cubby": 56.86},
    "hybrid": {"ee_path_length_cm": (57.0, 31.0), "ee_rotation_deg": (95.0, 52.0), "smooth_pct_cubby": 99.22},
}
#: issue 14's targets
TARGETS = {"mean_over_paper": 1.15, "spin_pct_max": 2.0, "first_step_pct_min": 95.0,
           "success_pct_min": {"global": 98.0, "hybrid": 86.0}, "accepted_per_core_hour_min": 10_000}
SPIN_DEG = 270.0


class PybulletFK:
    """right_gripper poses from pybullet's own forward kinematics (none of our robot code)."""

    def __init__(self):
        import pybullet as p
        import pybullet_data

        self._p = p
        self.client = p.connect(p.DIRECT)
        self.robot = p.loadURDF(os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf"),
                                useFixedBase=True, physicsClientId=self.client)
        names = {p.getJointInfo(self.robot, i, physicsClientId=self.client)[12].decode(): i
                 for i in range(p.getNumJoints(self.robot, physicsClientId=self.client))}
        self.link8 = names["panda_link8"]
        self.arm = [i for i in range(p.getNumJoints(self.robot, physicsClientId=self.client))
                    if p.getJointInfo(self.robot, i, physicsClientId=self.client)[2] == p.JOINT_REVOLUTE][:7]
        c, s = np.cos(3 * np.pi / 4), np.sin(3 * np.pi / 4)
        self.offset = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0.1], [0, 0, 0, 1.0]])

    def poses(self, traj: np.ndarray) -> np.ndarray:
        p = self._p
        out = np.empty((len(traj), 4, 4))
        for k, q in enumerate(traj):
            for j, v in zip(self.arm, q):
                p.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
            st = p.getLinkState(self.robot, self.link8, computeForwardKinematics=True, physicsClientId=self.client)
            T = np.eye(4)
            T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            T[:3, 3] = st[4]
            out[k] = T @ self.offset
        return out

    @staticmethod
    def path_and_rotation(poses: np.ndarray) -> tuple[float, float]:
        """EE path length [m] and rotation travelled [deg] (sum of successive geodesic angles)."""
        path = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())
        rel = np.einsum("kji,kjl->kil", poses[:-1, :3, :3], poses[1:, :3, :3])
        cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
        return path, float(np.degrees(np.arccos(cos)).sum())


def _expert_configs(job, retiming: str | None, clearance_margin_m: float | None = None) -> dict:
    """The job's expert configs, with the retiming and verification's clearance margin [m] overridden
    when given."""
    import dataclasses

    out = {}
    for name in EXPERTS:
        cfg = job.expert_config(name)
        if retiming is not None:
            cfg = dataclasses.replace(cfg, smoothing=dataclasses.replace(cfg.smoothing, retiming=retiming))
        if clearance_margin_m is not None:
            cfg = dataclasses.replace(cfg, verify=dataclasses.replace(cfg.verify, clearance_margin_m=clearance_margin_m))
        out[name] = cfg
    return out


def collect(args) -> tuple[list[dict], dict]:
    """Solve pairs of the paper mix until every expert attempted `args.trajectories` directions."""
    from datagen.config import load_job_config
    from datagen.sharding import expert_rng
    from experts.registry import get_expert
    from scenes.exceptions import SceneRejected
    from scenes.generate import build_problems

    job = load_job_config(str(args.config))
    sc = job.scenes
    mix, scene_configs, cand = sc.problem_mix(), sc.scene_configs(), sc.candidate_config()
    configs = _expert_configs(job, args.retiming, args.clearance_margin)
    experts = {n: get_expert(n, configs[n]) for n in args.experts}
    for e in experts.values():
        if hasattr(e, "warmup"):
            e.warmup()  # numba kernels compiled before the clock starts
    fk = PybulletFK()
    records: list[dict] = []
    attempted = Counter()
    scene_index, rejected_scenes = 0, 0
    t_start = time.perf_counter()
    while min(attempted[n] for n in args.experts) < args.trajectories:
        try:
            scene, problem_type, pairs = build_problems(args.seed, scene_index, mix, scene_configs,
                                                        sc.candidates_per_set, args.pairs_per_scene,
                                                        candidate_config=cand)
        except SceneRejected:
            rejected_scenes += 1
            scene_index += 1
            continue
        for pair in pairs:
            for name, expert in experts.items():
                if attempted[name] >= args.trajectories:
                    continue
                rng = expert_rng(args.seed, scene_index, pair.pair_index, name)
                w0, c0 = time.perf_counter(), time.process_time()
                outcomes = expert.solve_pair(pair, rng)
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                for o in outcomes:
                    attempted[name] += 1
                    rec = {"expert": name, "scene_type": scene.scene_type, "problem_type": problem_type,
                           "scene_index": scene_index, "pair_index": pair.pair_index, "direction": o.direction,
                           "accepted": bool(o.accepted), "error_codes": list(o.error_codes),
                           "wall_s": wall / len(outcomes), "cpu_s": cpu / len(outcomes),
                           "metrics": {k: (None if v is None or not np.isfinite(v) else float(v))
                                       for k, v in o.metrics.items()}}
                    if o.accepted:
                        path, rot = fk.path_and_rotation(fk.poses(np.asarray(o.trajectory)))
                        rec["pybullet"] = {"ee_path_length_m": path, "ee_rotation_deg": rot}
                    records.append(rec)
        scene_index += 1
        if args.progress:
            print(f"scene {scene_index}: " + ", ".join(f"{n} {attempted[n]}" for n in args.experts),
                  file=sys.stderr, flush=True)
    info = {"scenes": scene_index, "rejected_scenes": rejected_scenes, "elapsed_s": time.perf_counter() - t_start,
            "retiming": {n: configs[n].smoothing.retiming for n in args.experts},
            "clearance_margin_m": {n: configs[n].verify.clearance_margin_m for n in args.experts}}
    return records, info


def _ms(v) -> dict:
    v = np.asarray([x for x in v if x is not None], dtype=float)
    return {"mean": float(v.mean()) if len(v) else None, "sd": float(v.std()) if len(v) else None, "n": int(len(v))}


def summarize(records: list[dict], expert: str) -> dict:
    from experts.metrics import is_smooth_paper

    mine = [r for r in records if r["expert"] == expert]
    acc = [r for r in mine if r["accepted"]]
    m = lambda key: [r["metrics"].get(key) for r in acc]  # noqa: E731
    first = np.array([x for x in m("first_step_ratio") if x is not None])
    last = np.array([x for x in m("last_step_ratio") if x is not None])
    rot = np.array([x for x in m("ee_rotation_deg") if x is not None])
    jerk = np.array([x for x in m("max_jerk") if x is not None])

    def smooth(rows):
        ok = [is_smooth_paper(r["metrics"]["sparc_joint"], r["metrics"]["sparc_ee"]) for r in rows
              if r["metrics"].get("sparc_joint") is not None and r["metrics"].get("sparc_ee") is not None]
        return 100.0 * float(np.mean(ok)) if ok else None

    success = {}
    for st in SCENE_TYPES:
        rows = [r for r in mine if r["scene_type"] == st]
        n_acc, st_cpu = sum(r["accepted"] for r in rows), sum(r["cpu_s"] for r in rows)
        success[st] = {"attempted": len(rows), "accepted": n_acc,
                       "pct": 100.0 * n_acc / len(rows) if rows else None,
                       # issue 11's per-type rate on the paper mix (CPU of the solves)
                       "accepted_per_core_hour": 3600.0 * n_acc / st_cpu if st_cpu > 0 else None}
    cpu = sum(r["cpu_s"] for r in mine)
    # the tail: the share of the CPU the costliest 1 % and 5 % of the directions took
    costs = np.sort([r["cpu_s"] for r in mine])[::-1]
    tail = {f"top_{p}pct_cpu_share": float(costs[:max(1, len(costs) * p // 100)].sum() / cpu) if cpu > 0 else None
            for p in (1, 5)}
    tail["median_cpu_s"] = float(np.median(costs)) if len(costs) else None
    wall = sum(r["wall_s"] for r in mine)
    pb_path = [r["pybullet"]["ee_path_length_m"] for r in acc]
    pb_rot = [r["pybullet"]["ee_rotation_deg"] for r in acc]
    fk_diff = max([abs(a - b) for a, b in zip(pb_rot, m("ee_rotation_deg"))] + [0.0])
    fk_path_diff = max([abs(a - b) for a, b in zip(pb_path, m("ee_path_length_m"))] + [0.0])
    path_cm = _ms(100 * x for x in m("ee_path_length_m"))
    return {
        "attempted": len(mine), "accepted": len(acc),
        "ee_path_length_cm": path_cm,
        "ee_rotation_deg": _ms(m("ee_rotation_deg")),
        "pybullet_ee_path_length_cm": _ms(100 * x for x in pb_path),
        "pybullet_ee_rotation_deg": _ms(pb_rot),
        "pybullet_max_abs_diff": {"ee_path_length_m": fk_path_diff, "ee_rotation_deg": fk_diff},
        "rotation_beyond_direct_deg": _ms(m("ee_rotation_excess_deg")),
        "pct_turning_over_270": 100.0 * float(np.mean(rot > SPIN_DEG)) if len(rot) else None,
        "first_step_ratio": {"median": float(np.median(first)) if len(first) else None,
                             "p5": float(np.percentile(first, 5)) if len(first) else None,
                             "pct_ge_5": 100.0 * float(np.mean(first >= 0.05)) if len(first) else None},
        "last_step_ratio": {"median": float(np.median(last)) if len(last) else None,
                            "pct_ge_5": 100.0 * float(np.mean(last >= 0.05)) if len(last) else None},
        "joint_step_cv": {"median": float(np.median([x for x in m("joint_step_cv") if x is not None])) if acc else None},
        "duration_s": _ms(m("duration_s")),
        "max_jerk_p95": float(np.percentile(jerk, 95)) if len(jerk) else None,
        "high_jerk_pct_of_attempted": 100.0 * sum("high_jerk" in r["error_codes"] for r in mine) / len(mine) if mine else None,
        "failure_modes": dict(sorted(Counter(c for r in mine for c in r["error_codes"]).items())),
        "smooth_pct_paper_rule": smooth(acc),
        "smooth_pct_paper_rule_cubby": smooth([r for r in acc if r["scene_type"] == "cubby"]),
        "success_per_scene_type": success,
        "accepted_per_core_hour": 3600.0 * len(acc) / cpu if cpu > 0 else None,
        "accepted_per_wall_hour": 3600.0 * len(acc) / wall if wall > 0 else None,
        "cpu_tail": tail,
    }


def _f(v, d=1) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def _pm(d: dict, digits: int = 0) -> str:
    return "-" if d["mean"] is None else f"{d['mean']:.{digits}f} ± {d['sd']:.{digits}f}"


def _check(ok: bool | None) -> str:
    return "" if ok is None else (" ✓" if ok else " ✗")


def markdown(result: dict) -> str:
    s = result["summary"]
    names = [n for n in EXPERTS if n in s]
    head = "| per expert | " + " | ".join(f"{n} (n = {s[n]['accepted']}/{s[n]['attempted']})" for n in names) \
        + " | paper (Global / Hybrid) | target |"
    lines = [head, "|---" * (len(names) + 3) + "|"]
    T = TARGETS

    def row(label, cells, paper="—", target="—"):
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {paper} | {target} |")

    row("EE path [cm]", [_pm(s[n]["ee_path_length_cm"]) + _check(
        s[n]["ee_path_length_cm"]["mean"] is not None
        and s[n]["ee_path_length_cm"]["mean"] <= T["mean_over_paper"] * PAPER[n]["ee_path_length_cm"][0]) for n in names],
        "61 ± 39 / 57 ± 31", "≤ 1.15 × paper mean")
    row("EE path, pybullet FK [cm]", [_pm(s[n]["pybullet_ee_path_length_cm"]) for n in names])
    row("hand rotation travelled [°]", [_pm(s[n]["ee_rotation_deg"]) + _check(
        s[n]["ee_rotation_deg"]["mean"] is not None
        and s[n]["ee_rotation_deg"]["mean"] <= T["mean_over_paper"] * PAPER[n]["ee_rotation_deg"][0]) for n in names],
        "113 ± 55 / 95 ± 52", "≤ 1.15 × paper mean")
    row("hand rotation, pybullet FK [°]", [_pm(s[n]["pybullet_ee_rotation_deg"]) for n in names])
    row("rotation beyond direct [°]", [_pm(s[n]["rotation_beyond_direct_deg"]) for n in names])
    row("turning the hand > 270° [%]", [_f(s[n]["pct_turning_over_270"]) + _check(
        s[n]["pct_turning_over_270"] is not None and s[n]["pct_turning_over_270"] <= T["spin_pct_max"]) for n in names],
        "—", "≤ 2 %")
    row("first step ÷ mean step, median", [_f(s[n]["first_step_ratio"]["median"], 3) for n in names])
    row("first step ≥ 5 % of mean [%]", [_f(s[n]["first_step_ratio"]["pct_ge_5"]) + _check(
        s[n]["first_step_ratio"]["pct_ge_5"] is not None
        and s[n]["first_step_ratio"]["pct_ge_5"] >= T["first_step_pct_min"]) for n in names], "—", "≥ 95 %")
    row("last step ≥ 5 % of mean [%]", [_f(s[n]["last_step_ratio"]["pct_ge_5"]) for n in names])
    row("CV of joint step lengths, median", [_f(s[n]["joint_step_cv"]["median"], 2) for n in names])
    row("duration [s]", [_pm(s[n]["duration_s"], 2) for n in names])
    row("max jerk p95 [rad] / high_jerk [% of attempts]",
        [f"{_f(s[n]['max_jerk_p95'], 3)} / {_f(s[n]['high_jerk_pct_of_attempted'])}" for n in names], "—", "rare")
    row("paper's smooth %, all", [_f(s[n]["smooth_pct_paper_rule"]) for n in names])
    row("paper's smooth %, cubby", [_f(s[n]["smooth_pct_paper_rule_cubby"]) for n in names], "56.86 / 99.22")
    for st in SCENE_TYPES:
        row(f"success {st} [%]", [
            f"{_f(s[n]['success_per_scene_type'][st]['pct'])} ({s[n]['success_per_scene_type'][st]['accepted']}"
            f"/{s[n]['success_per_scene_type'][st]['attempted']})" + _check(
                None if s[n]["success_per_scene_type"][st]["pct"] is None
                else s[n]["success_per_scene_type"][st]["pct"] >= T["success_pct_min"][n]) for n in names],
            "—", "Global ≥ 98, Hybrid ≥ 86")
    row("accepted per core-hour (CPU)", [f"{_f(s[n]['accepted_per_core_hour'], 0)}" + _check(
        s[n]["accepted_per_core_hour"] is not None
        and s[n]["accepted_per_core_hour"] >= T["accepted_per_core_hour_min"]) for n in names], "—", "≥ 10,000")
    row("accepted per wall-hour (1 process)", [_f(s[n]["accepted_per_wall_hour"], 0) for n in names])
    row("accepted per core-hour: tabletop / cubby / merged cubby / dresser", [" / ".join(
        _f(s[n]["success_per_scene_type"][st].get("accepted_per_core_hour"), 0) for st in SCENE_TYPES)
        for n in names], "—", "issue 11: ≥ 25,000 each")
    row("CPU share of the costliest 1 % / 5 % of directions (median CPU s)", [
        f"{_f(100 * s[n]['cpu_tail']['top_1pct_cpu_share'], 0)} % / {_f(100 * s[n]['cpu_tail']['top_5pct_cpu_share'], 0)} %"
        f" ({_f(s[n]['cpu_tail']['median_cpu_s'], 3)})" if s[n]["cpu_tail"]["top_1pct_cpu_share"] is not None else "-"
        for n in names])
    la = result["loadavg"]
    lines.append("")
    lines.append(f"seed {result['seed']}, {result['info']['scenes']} scenes ({result['info']['rejected_scenes']} "
                 f"rejected), {result['pairs_per_scene']} pairs a scene, retiming {result['info']['retiming']}, "
                 f"clearance margin {result['info'].get('clearance_margin_m')} m, "
                 f"load average {la['start'][0]:.2f} at start / {la['end'][0]:.2f} at end (1 min), "
                 f"{result['info']['elapsed_s']:.0f} s")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=200, help="directions attempted per expert (default 200)")
    ap.add_argument("--seed", type=int, default=424242, help="held-out job seed")
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "paper.yaml", help="job config: mix and expert configs")
    ap.add_argument("--pairs-per-scene", type=int, default=2, help="start/target pairs a scene (each solved both ways)")
    ap.add_argument("--expert", choices=("global", "hybrid", "both"), default="both")
    ap.add_argument("--retiming", choices=("toppra", "min_jerk"), default=None, help="override the configs' retiming")
    ap.add_argument("--clearance-margin", type=float, default=None,
                    help="override verification's clearance_margin_m [m] for both experts (e.g. 0.005)")
    ap.add_argument("--out", type=Path, default=_HERE / "results" / "fidelity.json")
    ap.add_argument("--records", type=Path, default=None, help="also write every attempt (JSON lines) here")
    ap.add_argument("--progress", action="store_true", help="a line per scene on stderr")
    args = ap.parse_args(argv)
    if args.trajectories < 2:
        ap.error(f"--trajectories must be >= 2, got {args.trajectories}")
    args.experts = EXPERTS if args.expert == "both" else (args.expert,)
    load0 = os.getloadavg()
    records, info = collect(args)
    result = {
        "bench": "fidelity", "seed": args.seed, "config": str(args.config.resolve().relative_to(REPO))
        if args.config.resolve().is_relative_to(REPO) else str(args.config),
        "trajectories_per_expert": args.trajectories, "pairs_per_scene": args.pairs_per_scene, "info": info,
        "loadavg": {"start": list(load0), "end": list(os.getloadavg())}, "cpu_count": os.cpu_count(),
        "paper": PAPER, "targets": TARGETS,
        "summary": {n: summarize(records, n) for n in args.experts},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    if args.records is not None:  # every attempt with its metrics, one compact JSON line each
        args.records.parent.mkdir(parents=True, exist_ok=True)
        args.records.write_text("".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records))
    print(markdown(result))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # ompl 1.7.0 crashes in interpreter teardown
