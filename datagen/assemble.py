"""Turning task results (per scene) into one shard's ShardData, deterministically.

Row order inside a shard: scenes by index; within a scene, pairs by index, experts in job order,
directions forward then backward. Trajectory rows follow the same order. So the shard's bytes
depend only on the task results, not on when or where the tasks ran.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from schemas.arrays import OBSTACLE_ARRAYS
from schemas.index import rows_to_table
from schemas.shard import ShardData

from datagen.plan import ShardPlan
from datagen.volumes import pad_mask, pad_volume_table


def _pad(a: np.ndarray, n: int, quat: bool) -> np.ndarray:
    out = np.zeros((n, *a.shape[1:]), dtype=np.float32)
    if quat:
        out[:, 0] = 1.0
    out[: len(a)] = a
    return out


def assemble_shard(plan: ShardPlan, results: Mapping[int, dict]) -> ShardData:
    """The ShardData of `plan` from the per-scene results of datagen.tasks.solve_scenes."""
    scenes = [results[i] for i in plan.scene_indices if results[i]["ok"]]
    failed = [[int(results[i]["scene_index"]), results[i].get("reason", "")]
              for i in plan.scene_indices if not results[i]["ok"]]
    c = max([1] + [int(s["num_cuboids"]) for s in scenes])
    y = max([1] + [int(s["num_cylinders"]) for s in scenes])
    arrays: dict[str, list] = {name: [] for name in OBSTACLE_ARRAYS}
    for s in scenes:
        obs = s["obstacles"]
        for name in OBSTACLE_ARRAYS:
            n = c if name.startswith("cuboid") else y
            arrays[name].append(_pad(np.asarray(obs[name])[:n], n, name.endswith("quats")))
    out = {name: (np.stack(v) if v else np.zeros((0, c if name.startswith("cuboid") else y,
                                                    *((3,) if name.endswith("centers") or name == "cuboid_dims"
                                                      else (4,) if name.endswith("quats") else ())), np.float32))
           for name, v in arrays.items()}
    out["scene_id"] = np.array([s["scene_id"] for s in scenes], dtype=np.int64)
    out["scene_index"] = np.array([s["scene_index"] for s in scenes], dtype=np.int64)
    out["num_cuboids"] = np.array([s["num_cuboids"] for s in scenes], dtype=np.int32)
    out["num_cylinders"] = np.array([s["num_cylinders"] for s in scenes], dtype=np.int32)
    v = max([1] + [int(s.get("num_volumes", 0)) for s in scenes])
    empty = {"volume_centers": np.zeros((0, 3)), "volume_dims": np.zeros((0, 3)), "volume_quats": np.zeros((0, 4))}
    tables = [pad_volume_table(*(np.asarray(s.get("volumes", empty)[k])
                                 for k in ("volume_centers", "volume_dims", "volume_quats")), v)
              for s in scenes]
    out["num_volumes"] = np.array([int(s.get("num_volumes", 0)) for s in scenes], dtype=np.int32)
    for j, name in enumerate(("volume_centers", "volume_dims", "volume_quats")):
        out[name] = (np.stack([t[j] for t in tables]) if tables
                     else np.zeros((0, v, 3 if j < 2 else 4), np.float32))
    rows, trajs, targets, pids, scene_rows = [], [], [], [], []
    goal_volumes, negative_volumes = [], []
    for scene_row, s in enumerate(scenes):
        for r in s["rows"]:
            r = dict(r)
            k = r.pop("traj", None)
            r.update(split=plan.split, shard=plan.shard_id, scene_row=scene_row, row=-1)
            if r["accepted"]:
                r["row"] = len(trajs)
                trajs.append(s["trajectories"][k])
                targets.append(s["target_poses"][k])
                goal_volumes.append(int(s["goal_volumes"][k]) if "goal_volumes" in s else -1)
                negative_volumes.append(pad_mask(s["negative_volumes"][k], v) if "negative_volumes" in s
                                        else np.zeros(v, bool))
                pids.append(r["problem_id"])
                scene_rows.append(scene_row)
            rows.append(r)
    out["trajectories"] = np.stack(trajs).astype(np.float32) if trajs else np.zeros((0, 50, 7), np.float32)
    out["target_pose"] = np.stack(targets).astype(np.float32) if targets else np.zeros((0, 7), np.float32)
    out["problem_id"] = np.array(pids, dtype=np.int64)
    out["scene_row"] = np.array(scene_rows, dtype=np.int32)
    out["goal_volume"] = np.array(goal_volumes, dtype=np.int32)
    out["negative_volumes"] = np.stack(negative_volumes) if negative_volumes else np.zeros((0, v), bool)
    info = {
        "scene_indices": [int(i) for i in plan.scene_indices],
        "failed_scenes": failed,
        "timeouts": int(sum(results[i].get("timeouts", 0) for i in plan.scene_indices)),
        "crashes": int(sum(results[i].get("crashes", 0) for i in plan.scene_indices)),
    }
    return ShardData(shard_id=plan.shard_id, split=plan.split, arrays=out, index=rows_to_table(rows), info=info)


def merge_scene_parts(parts: list[dict], config: dict) -> dict:
    """One scene's result from the results of its work items (pair ranges), merged in pair order.

    A scene split into several tasks is built by each of them (a pure function of (seed, scene
    index)), so their scene facts agree; rows, trajectories and per-trajectory arrays are
    concatenated in pair order, so the merged result equals the one task that solved the whole
    scene. A part whose solver could not build the scene (every build crashed or timed out) while
    another part built it gets `worker_crash` / `timeout` rows for its pairs: nothing goes missing.

    Args:
        parts: datagen.tasks.solve_items results of one scene (any order).
        config: JobConfig.to_dict() of the job.
    """
    from datagen.tasks import failed_rows

    parts = sorted(parts, key=lambda r: r.get("pair_lo", 0))
    built = [r for r in parts if r["ok"]]
    if not built:
        # a deterministic reason (scene_rejected:...) wins over a crash or timeout of one part
        reason = next((r for r in parts if r.get("reason", "").startswith("scene_rejected")), parts[0])
        out = dict(reason)
    else:
        out = {k: v for k, v in built[0].items() if k not in ("rows", "trajectories", "target_poses", "goal_volumes",
                                                                "negative_volumes", "pair_lo", "pair_hi")}
    for k in ("timeouts", "crashes", "scene_rebuilds"):
        out[k] = int(sum(r.get(k, 0) for r in parts))
    if not built:
        return out
    pair_indices = built[0]["pair_indices"]
    experts = ("global", "hybrid") if config["experts"] == "both" else (config["experts"],)
    rows, trajs, targets, goals, negs = [], [], [], [], []
    for r in parts:
        if not r["ok"]:
            code = "timeout" if r.get("reason") == "scene_timeout" else "worker_crash"
            for k in range(r["pair_lo"], min(r["pair_hi"], len(pair_indices))):
                for e in experts:
                    rows.extend(failed_rows(config, out["scene_index"], pair_indices[k], e, code, float("nan"), out))
            continue
        offset = sum(len(t) for t in trajs)
        for row in r["rows"]:
            row = dict(row)
            if "traj" in row:
                row["traj"] += offset
            rows.append(row)
        trajs.append(r["trajectories"])
        targets.append(r["target_poses"])
        goals.append(r["goal_volumes"])
        negs.append(r["negative_volumes"])
    out["rows"] = rows
    out["trajectories"] = np.concatenate(trajs)
    out["target_poses"] = np.concatenate(targets)
    out["goal_volumes"] = np.concatenate(goals)
    out["negative_volumes"] = np.concatenate(negs)
    return out
