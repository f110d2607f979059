"""Procedural scenes (tabletop, cubby, merged cubby, dresser), start/target candidates, support
volumes and planning problems. See docs/scenes.md."""

from scenes.config import (
    PROBLEM_TYPES,
    SCENE_TYPES,
    CandidateConfig,
    CubbyConfig,
    DresserConfig,
    MergedCubbyConfig,
    ProblemMix,
    SceneConfig,
    TabletopConfig,
    config_class,
    config_from_dict,
    scene_config,
)
from scenes.exceptions import CandidatesExhausted, SceneConfigError, SceneRejected, ScenesError
from scenes.generate import build_problems, generate_scene, make_pairs, scene_rng
from scenes.primitives import Cuboid, Cylinder, Obstacles
from scenes.problem import Candidate, PlanningProblem, ProblemPair, Region, Scene

__all__ = [
    "PROBLEM_TYPES",
    "SCENE_TYPES",
    "CandidateConfig",
    "CubbyConfig",
    "DresserConfig",
    "MergedCubbyConfig",
    "ProblemMix",
    "SceneConfig",
    "TabletopConfig",
    "config_class",
    "config_from_dict",
    "scene_config",
    "CandidatesExhausted",
    "SceneConfigError",
    "SceneRejected",
    "ScenesError",
    "build_problems",
    "generate_scene",
    "make_pairs",
    "scene_rng",
    "Cuboid",
    "Cylinder",
    "Obstacles",
    "Candidate",
    "PlanningProblem",
    "ProblemPair",
    "Region",
    "Scene",
]
