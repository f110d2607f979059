"""What a task returns for one work item (a scene's pair range), and the index rows it holds.

An `ItemResult` carries the scene as a schemas.records.SceneRecord, every attempted problem as an
index row (a dict of schemas.index columns but the shard-level ones: split, shard, row,
scene_row) and every accepted problem's arrays as a schemas.records.TrajectoryRecord, in the same
order as the accepted rows. The driver merges a scene's items (datagen.assemble.merge_scene_parts)
and stacks the shard's records into its arrays (schemas.records.stack_records), so no array name,
dtype or shape is spelled here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from schemas.ids import DIRECTIONS, problem_id
from schemas.index import DEFAULT_FINGER_WIDTH_M, metric_values
from schemas.records import SceneRecord, TrajectoryRecord


@dataclass
class ItemResult:
    """The outcome of one work item: scene `scene_index`, pair positions [pair_lo, pair_hi).

    Attributes:
        reason: None when the scene was built; else why not (scene_rejected:<why> | scene_crash |
            scene_timeout) and there are no rows.
        scene: the built scene's record (None when not built).
        scene_type, problem_type: the scene's index facts (scene_type may be known for a rejected scene).
        pair_indices: every pair index of the scene (not only this item's).
        rows: index rows of this item's problems, in pair, expert (job order), direction order.
        trajectories: one record per accepted row, in row order.
        timeouts, crashes, scene_rebuilds: hard timeouts, solver deaths and scene rebuilds on a
            fresh child.
        build_s, solve_s: wall seconds the actor waited for scene builds and for solves (phase
            timings of the job summary; not part of the dataset).
        build_cpu_s, solve_cpu_s: CPU seconds the solver child spent on them (the same timings
            in CPU time, which other users of the machine do not inflate).
        shared_cpu_s: CPU seconds the scene's candidates spent building checkers the experts then
            reused (datagen.solver: what the experts alone would have spent on them).
    """

    scene_index: int
    pair_lo: int = 0
    pair_hi: int = 0
    reason: str | None = None
    scene: SceneRecord | None = None
    scene_type: str | None = None
    problem_type: str | None = None
    pair_indices: tuple[int, ...] = ()
    rows: list[dict] = field(default_factory=list)
    trajectories: list[TrajectoryRecord] = field(default_factory=list)
    timeouts: int = 0
    crashes: int = 0
    scene_rebuilds: int = 0
    build_s: float = 0.0
    solve_s: float = 0.0
    build_cpu_s: float = 0.0
    solve_cpu_s: float = 0.0
    shared_cpu_s: float = 0.0

    @property
    def ok(self) -> bool:
        """Whether the scene was built (its problems have rows)."""
        return self.reason is None

    @property
    def accepted(self) -> int:
        return sum(1 for r in self.rows if r["accepted"])

    def facts(self) -> dict:
        """{"scene_id", "scene_type", "problem_type"} of the built scene (for its index rows)."""
        return {"scene_id": int(self.scene.scene_id), "scene_type": self.scene_type,
                "problem_type": self.problem_type}


def job_experts(config: Mapping) -> tuple[str, ...]:
    """The experts of a job (JobConfig.to_dict()), in the order their rows are written."""
    return ("global", "hybrid") if config["experts"] == "both" else (str(config["experts"]),)


def outcome_row(config: Mapping, scene_index: int, pair_index: int, expert: str, direction: str,
                scene: Mapping, outcome: Mapping) -> dict:
    """One index row (without split, shard, row, scene_row) of a solved or failed problem.

    Args:
        config: JobConfig.to_dict() of the job.
        scene: {"scene_id", "scene_type", "problem_type"} (ItemResult.facts()).
        outcome: {"accepted", "error_codes", "plan_time_s", "total_time_s", "metrics"} (the
            solver child's answer; metrics may be partial).
    """
    return {
        "problem_id": problem_id(config["seed"], scene_index, pair_index, direction, expert),
        "scene_id": scene["scene_id"], "scene_index": scene_index, "pair_index": pair_index,
        "scene_type": scene["scene_type"], "problem_type": scene["problem_type"], "expert": expert,
        "direction": direction, "accepted": bool(outcome["accepted"]),
        "error_codes": list(outcome["error_codes"]), "seed": config["seed"],
        "plan_time_s": outcome["plan_time_s"], "total_time_s": outcome["total_time_s"],
        "finger_width_m": float(config.get("finger_width", DEFAULT_FINGER_WIDTH_M)),
        **metric_values(outcome.get("metrics", {})),
    }


def failed_rows(config: Mapping, scene_index: int, pair_index: int, expert: str, code: str,
                elapsed: float, scene: Mapping) -> list[dict]:
    """The two rows (forward, backward) of a (pair, expert) that produced no outcome, with error
    code `code` (timeout | worker_crash); `scene` as in outcome_row."""
    return [outcome_row(config, scene_index, pair_index, expert, d, scene,
                        {"accepted": False, "error_codes": [code], "plan_time_s": math.nan,
                         "total_time_s": elapsed, "metrics": {}}) for d in DIRECTIONS]
