"""Scene generation and start/target pairs: the entry points the experts and datagen use.

- :func:`generate_scene` — one scene of a type, a pure function of (config, rng state).
- :func:`make_pairs` — candidate sets and all their ordered pairs for one problem type.
- :func:`build_problems` — the whole per-scene step of a job: rng from
  ``SeedSequence([job_seed, scene_index])``, (scene type, problem type) from the mix, scene and
  pairs, with deterministic, bounded retries of rejected scenes;
  :func:`build_problems_with_checkers` also hands back the candidates' open checkers (datagen's
  solver gives them to the experts, so a scene's mesh ensemble is built once, not three times).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from scenes.candidates import CandidateChecks, neutral_candidates, task_candidates
from scenes.config import (
    MAX_CUBOIDS,
    MAX_CYLINDERS,
    CandidateConfig,
    ProblemMix,
    SceneConfig,
    check_problem_type,
    check_scene_type,
    config_class,
)
from scenes.exceptions import CandidatesExhausted, SceneConfigError, SceneRejected
from robot.collision.scene_checks import SceneCheckers
from robot.constants import FINGER_WIDTH
from scenes.problem import ProblemPair, Scene
from scenes.registry import resolve

__all__ = [
    "MAX_CUBOIDS",
    "MAX_CYLINDERS",
    "generate_scene",
    "make_pairs",
    "build_problems",
    "build_problems_with_checkers",
    "scene_rng",
]



def scene_rng(job_seed: int, scene_index: int) -> np.random.Generator:
    """The rng of one scene of a job: PCG64 seeded by SeedSequence([job_seed, scene_index])."""
    return np.random.default_rng(np.random.SeedSequence([int(job_seed), int(scene_index)]))


def generate_scene(scene_type: str, config: SceneConfig | None, rng: np.random.Generator) -> Scene:
    """One scene of `scene_type` (config None: the type's default config).

    Raises:
        SceneConfigError: unknown scene type or a config of another type.
        SceneRejected: the scene has ≥ 40 cuboids or ≥ 40 cylinders, or its generator rejected it.
    """
    check_scene_type(scene_type)
    cls = config_class(scene_type)
    if config is None:
        config = cls()
    elif type(config) is not cls:
        raise SceneConfigError(f"scene type {scene_type!r} needs a {cls.__name__}, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise SceneConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    scene = resolve(scene_type, "generator")(config, rng)
    obs = scene.obstacles
    if obs.num_cuboids >= MAX_CUBOIDS:
        raise SceneRejected("too_many_cuboids", f"{obs.num_cuboids} cuboids (limit {MAX_CUBOIDS - 1})")
    if obs.num_cylinders >= MAX_CYLINDERS:
        raise SceneRejected("too_many_cylinders", f"{obs.num_cylinders} cylinders (limit {MAX_CYLINDERS - 1})")
    return scene


def _set_size(candidates_per_set: int, max_pairs: int | None) -> int:
    if max_pairs is None:
        return candidates_per_set
    return max(1, min(candidates_per_set, math.ceil(math.sqrt(max_pairs))))


def make_pairs(
    scene: Scene,
    problem_type: str,
    rng: np.random.Generator,
    candidates_per_set: int = 7,
    max_pairs: int | None = None,
    job_seed: int = 0,
    scene_index: int = 0,
    candidate_config: CandidateConfig | None = None,
    checks: CandidateChecks | None = None,
    *,
    finger_width: float = FINGER_WIDTH,
) -> list[ProblemPair]:
    """Two candidate sets and all their ordered pairs (set A × set B), as in the reference.

    - neutral: A = neutral configurations, B = task targets (any region of the scene);
    - task: A = task targets in the start region, B = task targets in the target region
      (two distinct pockets / drawers; for tabletop both sets are drawn over the table).

    Each pair is planned forward (A → B) and backward by the experts, so ~7 × 7 × 2 = 98 problems a
    scene. With `max_pairs`, sets of ⌈√max_pairs⌉ candidates are drawn and `max_pairs` pairs chosen
    at random (in pair order). Pair indices are 0, 1, … in (a, b) row-major order of the kept pairs.

    `finger_width` [m per finger, 0 to 0.04] is the opening the candidates are checked at (arm,
    floating gripper and ensemble) and the pairs carry to their problems; `checks`, when given,
    must be at that width.

    Raises:
        CandidatesExhausted: a set came out empty.
        SceneConfigError: `checks` at another finger width.
    """
    check_problem_type(problem_type)
    if isinstance(candidates_per_set, bool) or not isinstance(candidates_per_set, (int, np.integer)) or candidates_per_set < 1:
        raise SceneConfigError(f"candidates_per_set must be an integer >= 1, got {candidates_per_set!r}")
    if max_pairs is not None and (isinstance(max_pairs, bool) or not isinstance(max_pairs, (int, np.integer)) or max_pairs < 1):
        raise SceneConfigError(f"max_pairs must be None or an integer >= 1, got {max_pairs!r}")
    cfg = candidate_config or CandidateConfig()
    if checks is not None:
        if checks.finger_width != finger_width:
            raise SceneConfigError(f"checks are at finger_width {checks.finger_width}, the pairs at {finger_width}")
        return _make_pairs(scene, problem_type, rng, candidates_per_set, max_pairs, job_seed, scene_index, cfg, checks)
    checks = CandidateChecks(scene.obstacles, verify=cfg.verify_with_ensemble, finger_width=finger_width)
    try:
        return _make_pairs(scene, problem_type, rng, candidates_per_set, max_pairs, job_seed, scene_index, cfg, checks)
    finally:
        checks.close()


def _make_pairs(scene, problem_type, rng, candidates_per_set, max_pairs, job_seed, scene_index, cfg, checks):
    n = _set_size(int(candidates_per_set), max_pairs)
    if problem_type == "neutral":
        set_a = neutral_candidates(scene, n, rng, checks=checks, config=cfg)
        if not set_a:
            raise CandidatesExhausted("no_neutral_candidates", "no collision-free neutral configuration found")
        set_b = task_candidates(scene, n, rng, region=None, checks=checks, config=cfg)
    else:
        ra, rb = scene.task_regions if scene.task_regions is not None else (None, None)
        set_a = task_candidates(scene, n, rng, region=ra, checks=checks, config=cfg)
        if not set_a:
            raise CandidatesExhausted("no_start_candidates", "no collision-free start target found")
        set_b = task_candidates(scene, n, rng, region=rb, checks=checks, config=cfg)
    if not set_b:
        raise CandidatesExhausted("no_target_candidates", "no collision-free target found")
    combos = [(a, b) for a in range(len(set_a)) for b in range(len(set_b))]
    if max_pairs is not None and len(combos) > max_pairs:
        keep = np.sort(rng.choice(len(combos), size=max_pairs, replace=False))
        combos = [combos[i] for i in keep]
    return [
        ProblemPair(
            job_seed=job_seed,
            scene_index=scene_index,
            pair_index=k,
            scene_type=scene.scene_type,
            problem_type=problem_type,
            obstacles=scene.obstacles,
            start=set_a[a],
            goal=set_b[b],
            finger_width=checks.finger_width,
        )
        for k, (a, b) in enumerate(combos)
    ]


def build_problems(
    job_seed: int,
    scene_index: int,
    mix: ProblemMix | None = None,
    configs: Mapping[str, SceneConfig] | None = None,
    candidates_per_set: int = 7,
    max_pairs: int | None = None,
    candidate_config: CandidateConfig | None = None,
    max_attempts: int = 20,
    *,
    finger_width: float = FINGER_WIDTH,
) -> tuple[Scene, str, list[ProblemPair]]:
    """The per-scene step of a job: a deterministic function of its arguments.

    The rng is :func:`scene_rng` (job_seed, scene_index); (scene type, problem type) is drawn from
    `mix` first; rejected scenes (SceneRejected, including empty candidate sets) are regenerated from
    the same rng stream, at most `max_attempts` scenes. The accepted scene's
    ``params["rejected_attempts"]`` lists the reasons of the earlier attempts. Candidates are
    checked, and the pairs planned, at `finger_width` [m per finger] (the job's ``finger_width``).

    Returns:
        (scene, problem_type, pairs).

    Raises:
        SceneRejected: reason "attempts_exhausted" when every attempt was rejected; its
            ``attempts`` attribute lists the reasons.
    """
    scene, problem_type, pairs, checkers = build_problems_with_checkers(
        job_seed, scene_index, mix, configs, candidates_per_set, max_pairs, candidate_config, max_attempts,
        finger_width=finger_width)
    checkers.close()
    return scene, problem_type, pairs


def build_problems_with_checkers(
    job_seed: int,
    scene_index: int,
    mix: ProblemMix | None = None,
    configs: Mapping[str, SceneConfig] | None = None,
    candidates_per_set: int = 7,
    max_pairs: int | None = None,
    candidate_config: CandidateConfig | None = None,
    max_attempts: int = 20,
    *,
    finger_width: float = FINGER_WIDTH,
) -> tuple[Scene, str, list[ProblemPair], SceneCheckers]:
    """:func:`build_problems` (same arguments, same scene and pairs), plus the accepted scene's
    :class:`~robot.collision.scene_checks.SceneCheckers`: the checkers its candidates were checked
    with (sphere model, and the mesh ensemble when ``verify_with_ensemble``), still open, for the
    experts to reuse on the pairs (they share ``scene.obstacles``; ``checkers.serves(pair.obstacles,
    finger_width)``). The caller closes it (``checkers.close()``); rejected attempts' are closed here.
    """
    mix = mix or ProblemMix()
    configs = dict(configs or {})
    for name in configs:
        check_scene_type(name)
    if isinstance(max_attempts, bool) or not isinstance(max_attempts, int) or max_attempts < 1:
        raise SceneConfigError(f"max_attempts must be an integer >= 1, got {max_attempts!r}")
    cfg = candidate_config or CandidateConfig()
    rng = scene_rng(job_seed, scene_index)
    scene_type, problem_type = mix.draw(rng)
    config = configs.get(scene_type)
    reasons: list[str] = []
    for _ in range(max_attempts):
        checks = None
        try:
            scene = generate_scene(scene_type, config, rng)
            checks = CandidateChecks(scene.obstacles, verify=cfg.verify_with_ensemble, finger_width=finger_width)
            pairs = make_pairs(scene, problem_type, rng, candidates_per_set=candidates_per_set, max_pairs=max_pairs,
                               job_seed=job_seed, scene_index=scene_index, candidate_config=cfg, checks=checks,
                               finger_width=finger_width)
        except SceneRejected as exc:
            if checks is not None:
                checks.close()
            reasons.append(exc.reason)
            continue
        except BaseException:
            if checks is not None:
                checks.close()
            raise
        params = dict(scene.params)
        params["rejected_attempts"] = list(reasons)
        return dataclasses.replace(scene, params=params), problem_type, pairs, checks.checkers
    raise _attempts_exhausted(scene_type, problem_type, reasons)


def _attempts_exhausted(scene_type: str, problem_type: str, reasons: list[str]) -> SceneRejected:
    """The SceneRejected of a scene whose every attempt was rejected: reason "attempts_exhausted",
    with ``attempts`` (the reasons), ``scene_type`` and ``problem_type`` attributes."""
    exc = SceneRejected(
        "attempts_exhausted",
        f"{scene_type}/{problem_type}: {len(reasons)} scenes rejected ({', '.join(reasons)})",
    )
    exc.attempts = reasons
    exc.scene_type = scene_type
    exc.problem_type = problem_type
    return exc
