"""Turning task results (per scene) into one shard's ShardData, deterministically.

Row order inside a shard: scenes by index; within a scene, pairs by index, experts in job order,
directions forward then backward. Trajectory rows follow the same order. So the shard's bytes
depend only on the task results, not on when or where the tasks ran. The arrays are stacked from
the results' typed records by schemas.records.stack_records; nothing here names an array.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from schemas.index import rows_to_table
from schemas.records import stack_records
from schemas.shard import ShardData

from datagen.results import ItemResult, failed_rows, job_experts
from datagen.sharding import ShardAssignment


def assemble_shard(shard: ShardAssignment, results: Mapping[int, ItemResult]) -> ShardData:
    """The ShardData of `shard` from one merged ItemResult per scene (merge_scene_parts)."""
    scenes = [results[i] for i in shard.scene_indices if results[i].ok]
    rows, trajectories, scene_rows = [], [], []
    for scene_row, s in enumerate(scenes):
        accepted = iter(s.trajectories)
        for r in s.rows:
            r = dict(r, split=shard.split, shard=shard.shard_id, scene_row=scene_row, row=-1)
            if r["accepted"]:
                r["row"] = len(trajectories)
                trajectories.append(next(accepted))
                scene_rows.append(scene_row)
            rows.append(r)
    info = {
        "scene_indices": [int(i) for i in shard.scene_indices],
        "failed_scenes": [[int(i), results[i].reason or ""] for i in shard.scene_indices if not results[i].ok],
        "timeouts": int(sum(results[i].timeouts for i in shard.scene_indices)),
        "crashes": int(sum(results[i].crashes for i in shard.scene_indices)),
    }
    arrays = stack_records([s.scene for s in scenes], trajectories, scene_rows)
    return ShardData(shard_id=shard.shard_id, split=shard.split, arrays=arrays, index=rows_to_table(rows), info=info)


def merge_scene_parts(parts: list[ItemResult], config: Mapping) -> ItemResult:
    """One scene's result from the results of its work items (pair ranges), merged in pair order.

    A scene split into several tasks is built by each of them (a pure function of (seed, scene
    index)), so their scene records agree; rows and trajectory records are concatenated in pair
    order, so the merged result equals the one task that solved the whole scene. A part whose
    solver could not build the scene (every build crashed or timed out) while another part built
    it gets `worker_crash` / `timeout` rows for its pairs: nothing goes missing.

    Args:
        parts: datagen.tasks.solve_items results of one scene (any order).
        config: JobConfig.to_dict() of the job.
    """
    parts = sorted(parts, key=lambda r: r.pair_lo)
    built = [r for r in parts if r.ok]
    counts = {k: int(sum(getattr(r, k) for r in parts)) for k in ("timeouts", "crashes", "scene_rebuilds")}
    if not built:
        # a deterministic reason (scene_rejected:...) wins over a crash or timeout of one part
        first = next((r for r in parts if (r.reason or "").startswith("scene_rejected")), parts[0])
        return dataclasses.replace(first, pair_lo=0, pair_hi=0, rows=[], trajectories=[], **counts)
    out = dataclasses.replace(built[0], pair_lo=parts[0].pair_lo, pair_hi=parts[-1].pair_hi, rows=[],
                              trajectories=[], **counts)
    for r in parts:
        if r.ok:
            out.rows.extend(r.rows)
            out.trajectories.extend(r.trajectories)
            continue
        code = "timeout" if r.reason == "scene_timeout" else "worker_crash"
        for pair_index in out.pair_indices[r.pair_lo:r.pair_hi]:
            for e in job_experts(config):
                out.rows.extend(failed_rows(config, out.scene_index, pair_index, e, code, math.nan, out.facts()))
    return out
