"""The end of a job: which queued task goes next, and to whom, so the solvers finish together.

While much work is queued, the driver hands tasks out in shard order, two per solver (one running,
one queued behind it, so no solver waits on the driver between tasks). At the end that order and
that prefetch make solvers idle: the last task handed out may be a cubby scene that takes four
times a tabletop's, and a solver may hold a queued task while another has nothing. Three rules
take care of the end, all runtime only (the driver merges a scene's pair ranges in pair order,
whoever solved them when, so the dataset is the same):

- the tail rule, `datagen.sharding.tail_pairs`: a task handed out holds at most its share of the
  pairs still queued (the driver cuts longer ones);
- **longest predicted first** (`TaskCosts`, `longest_first`): once the queue holds at most
  `LONGEST_FIRST_TASKS` tasks per solver, the next task handed out is the one with the most
  predicted work, predicted from the seconds per pair position the job's solvers have spent on
  scenes of its type so far (a greedy longest-processing-time order: the short tasks fill the
  gaps at the very end);
- **one task per solver at the end** (`tail_depth`): once fewer tasks are queued than the solvers
  have prefetch slots, a solver gets a task only when it holds none, so the last tasks go to
  whichever solver is free first instead of queueing behind a running one.

Measured on the default config (1 pair a scene, 2 solvers; a simulation over the measured task
times of a 400-problem job, docs/benchmarks.md): the two solvers' last results came 0.44 s apart on
average with neither rule, 0.31 s with one task per solver at the end, 0.15 s with both.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

#: Tasks per solver the queue may hold for longest-predicted-first to pick the next one.
LONGEST_FIRST_TASKS = 8
#: At most this many queued tasks are compared (a cluster of thousands of solvers reorders only
#: its last tasks; each pick costs one prediction per task compared).
LONGEST_FIRST_MAX = 512


class TaskCosts:
    """Seconds per pair position by scene type, learned from the job's own results.

    Args:
        scene_type_of: scene index -> its scene type before it is built (the round_robin mix
            decides it, datagen.sharding.scene_mix_entry), or None where only the build tells
            (the scene's range is then predicted at the mean of every type).
    """

    def __init__(self, scene_type_of: Callable[[int], str | None]):
        self.scene_type_of = scene_type_of
        self.seconds: dict[str | None, float] = {}
        self.positions: dict[str | None, int] = {}

    def record(self, scene_type: str | None, pair_lo: int, pair_hi: int, seconds: float) -> None:
        """One finished work item: `seconds` (its scene build and solves, wall) for pair positions
        [pair_lo, pair_hi) of a scene of `scene_type`."""
        n = int(pair_hi) - int(pair_lo)
        if n <= 0 or scene_type is None:
            return
        self.seconds[scene_type] = self.seconds.get(scene_type, 0.0) + float(seconds)
        self.positions[scene_type] = self.positions.get(scene_type, 0) + n

    def per_position(self, scene_type: str | None) -> float:
        """Mean seconds per pair position of `scene_type` so far (every type's mean for a type not
        seen yet or not known; 1.0 before any result)."""
        n = self.positions.get(scene_type, 0)
        if n:
            return self.seconds[scene_type] / n
        total = sum(self.positions.values())
        return sum(self.seconds.values()) / total if total else 1.0

    def predict(self, items: Iterable[Sequence[int]]) -> float:
        """Predicted seconds of a task's work items (scene_index, pair_lo, pair_hi)."""
        return sum((int(hi) - int(lo)) * self.per_position(self.scene_type_of(int(s))) for s, lo, hi in items)


def longest_first(tasks: Sequence[Sequence], costs: TaskCosts, solvers: int) -> int:
    """Index of the queued task to hand out next: 0 (queue order) while more than
    LONGEST_FIRST_TASKS per solver are queued; else the one with the most predicted work (the
    first of equals). `tasks`: (shard, work items, tries) in queue order."""
    if len(tasks) > min(LONGEST_FIRST_MAX, LONGEST_FIRST_TASKS * max(1, int(solvers))) or len(tasks) < 2:
        return 0
    predicted = [costs.predict(task[1]) for task in tasks]
    return max(range(len(predicted)), key=predicted.__getitem__)


def tail_depth(queued_tasks: int, solvers: int, depth: int) -> int:
    """Tasks a solver may hold: `depth` while at least `depth` are queued per solver, else 1."""
    return depth if int(queued_tasks) >= int(depth) * max(1, int(solvers)) else 1


__all__ = ["LONGEST_FIRST_MAX", "LONGEST_FIRST_TASKS", "TaskCosts", "longest_first", "tail_depth"]
