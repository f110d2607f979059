"""Compile the solver's numba kernels into numba's on-disk cache before a job needs them.

The kernels of robot/ (IK, collision) and experts/ (the fabric, the SE(3) planner's checks) are
compiled on first use and cached on disk (`cache=True`: beside the sources in `__pycache__`, or
under `$NUMBA_CACHE_DIR`). On a fresh install the first job pays the compile, ≈ 30 CPU-s in every
solver process at once, so its first trajectory is committed after ≈ 35 s instead of ≈ 3 s
(docs/benchmarks.md, round 8). `warm_solver` runs the work of a first task in this process (a
solver's warm-up, one scene of every scene type of the job's mix, one pair of each with every
expert) so that every later process loads the kernels instead; `mpigen warmup` is its command.
The training loader's kernels (training/) are not among them: they compile on its first sample
(≈ 5 s once).

`kernel_stats` reads numba's own counters (`Dispatcher.stats`): how many signatures were compiled
(cache misses) and how many were loaded from the cache (hits) in this process.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass

from datagen.config import JobConfig

#: The packages whose numba kernels are counted.
PACKAGES: tuple[str, ...] = ("robot", "scenes", "experts", "datagen", "training")

#: Scene indices tried per mix entry before that entry is reported as not warmed (a rejected
#: scene, e.g. a dresser whose candidate search found no pair, is tried with the next index).
SCENE_TRIES = 4


@dataclass(frozen=True)
class KernelStats:
    """numba dispatchers of PACKAGES in this process and their signatures' origin."""

    kernels: int  # dispatchers with at least one compiled or loaded signature
    compiled: int  # signatures compiled here (numba's cache misses)
    loaded: int  # signatures loaded from numba's cache (hits)


@dataclass(frozen=True)
class WarmupReport:
    """What `warm_solver` did."""

    entries: tuple[str, ...]  # "scene_type/problem_type" of the mix a scene was built and solved for
    missed: tuple[str, ...]  # entries whose SCENE_TRIES scenes were all rejected
    experts: tuple[str, ...]
    problems: int  # (scene, pair, expert) solves run, both directions each
    seconds: float
    kernels: KernelStats


def kernel_stats(packages: tuple[str, ...] = PACKAGES) -> KernelStats:
    """Count the numba dispatchers of the imported modules of `packages` and their signatures."""
    from numba.core.dispatcher import Dispatcher

    seen: set[int] = set()
    kernels = compiled = loaded = 0
    for name, module in list(sys.modules.items()):
        if module is None or name.split(".")[0] not in packages:
            continue
        for value in list(vars(module).values()):
            if not isinstance(value, Dispatcher) or id(value) in seen:
                continue
            seen.add(id(value))
            stats = value.stats
            misses, hits = sum(stats.cache_misses.values()), sum(stats.cache_hits.values())
            if misses or hits:
                kernels += 1
                compiled += misses
                loaded += hits
    return KernelStats(kernels, compiled, loaded)


def warm_solver(config: JobConfig) -> WarmupReport:
    """Run a first task's work for `config` in this process (see the module docstring).

    The scenes are drawn in round-robin order of the job's mix (one of each (scene type, problem
    type) entry); their results are discarded and nothing is written. It runs without the job's
    hard per-problem timeout (no child process): the experts' own `time_limit_s` bound each solve.
    Returns the report with `kernel_stats()`.
    """
    from datagen.solver import SolverState

    t0 = time.perf_counter()
    config = config.replace(scenes=dataclasses.replace(config.scenes, order="round_robin"))
    state = SolverState(config.to_dict())
    state.warmup()
    entries = config.scenes.mix_entries()
    warmed, missed, problems = [], [], 0
    try:
        for j, (scene_type, problem_type) in enumerate(entries):
            entry = f"{scene_type}/{problem_type}"
            for attempt in range(SCENE_TRIES):
                index = j + attempt * len(entries)
                header, _ = state.build_scene(index)
                if header["ok"]:
                    break
            else:
                missed.append(entry)
                continue
            for expert in config.expert_names:
                state.solve(index, header["pair_indices"][0], expert, hang=False)
                problems += 1
            warmed.append(entry)
    finally:
        state.release_checkers()
    return WarmupReport(entries=tuple(warmed), missed=tuple(missed), experts=tuple(config.expert_names),
                        problems=problems, seconds=time.perf_counter() - t0, kernels=kernel_stats())
