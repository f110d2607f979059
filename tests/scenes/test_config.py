"""Scene configs and the problem mix: defaults, presets, validation errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpigen.errors import MpigenError, UsageError
from scenes import (
    SCENE_TYPES,
    CandidateConfig,
    CubbyConfig,
    DresserConfig,
    ProblemMix,
    SceneConfigError,
    TabletopConfig,
    config_from_dict,
    generate_scene,
    make_pairs,
    scene_config,
)


def test_registry_names():
    assert SCENE_TYPES == ("tabletop", "cubby", "merged_cubby", "dresser")
    for name in SCENE_TYPES:
        assert scene_config(name).scene_type == name
        assert scene_config(name, "paper").scene_type == name


def test_reference_defaults_and_paper_preset():
    ref = CubbyConfig()
    assert ref.left_y == (0.6, 0.8) and ref.depth == (0.15, 0.55) and ref.yaw == pytest.approx((-math.pi / 18, math.pi / 18))
    paper = scene_config("cubby", "paper")
    assert paper.depth == (0.2, 0.35)
    assert paper.thickness == (0.01, 0.02)
    assert paper.yaw == pytest.approx((-math.radians(40), math.radians(40)))
    # 120–160 cm wide and 30–60 cm tall by independent edges
    assert paper.left_y[0] - paper.right_y[1] == pytest.approx(1.2)
    assert paper.left_y[1] - paper.right_y[0] == pytest.approx(1.6)
    assert paper.top_z[0] - paper.bottom_z[1] == pytest.approx(0.3)
    assert paper.top_z[1] - paper.bottom_z[0] == pytest.approx(0.6)
    assert TabletopConfig().num_objects == (3, 14)
    assert scene_config("tabletop", "paper").num_objects == (3, 15)
    d = DresserConfig()
    assert (d.wall_thickness, d.face_thickness, d.drawer_wall_thickness) == (0.01, 0.019, 0.004)


def test_overrides_and_dict_round_trip():
    cfg = scene_config("dresser", yaw=(1.0, 2.0))
    assert cfg.yaw == (1.0, 2.0)
    again = config_from_dict("dresser", cfg.to_dict())
    assert again == cfg
    assert config_from_dict("cubby", {"ranges": "paper"}) == scene_config("cubby", "paper")


def test_negative_range_is_rejected():
    with pytest.raises(SceneConfigError, match=r"CubbyConfig.depth is a negative range"):
        CubbyConfig(depth=(0.5, 0.2))
    with pytest.raises(SceneConfigError, match=r"TabletopConfig.height must lie within"):
        TabletopConfig(height=(-0.1, 0.4))
    with pytest.raises(SceneConfigError, match=r"p_lbend"):
        TabletopConfig(p_lbend=1.5)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_any_reversed_range_is_rejected(a, b):
    lo, hi = min(a, b), max(a, b)
    if hi - lo < 1e-9:
        return
    with pytest.raises(SceneConfigError, match="negative range"):
        DresserConfig(width=(hi + 0.8, lo + 0.8))
    assert DresserConfig(width=(lo + 0.8, hi + 0.8)).width == (lo + 0.8, hi + 0.8)


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(SceneConfigError, match=r"unknown scene type 'kitchen'; valid scene types: tabletop, cubby, merged_cubby, dresser"):
        scene_config("kitchen")
    with pytest.raises(SceneConfigError, match=r"valid presets: reference, paper"):
        scene_config("cubby", ranges="book")
    with pytest.raises(SceneConfigError, match=r"unknown CubbyConfig field\(s\) colour"):
        scene_config("cubby", colour="red")
    with pytest.raises(SceneConfigError, match="unknown scene type"):
        generate_scene("kitchen", None, np.random.default_rng(0))
    # the errors are usage errors (the CLI prints one line, exit 2) and mpigen errors
    assert issubclass(SceneConfigError, UsageError) and issubclass(SceneConfigError, MpigenError)


def test_config_of_another_type_is_rejected():
    with pytest.raises(SceneConfigError, match="needs a CubbyConfig, got DresserConfig"):
        generate_scene("cubby", DresserConfig(), np.random.default_rng(0))


def test_bad_problem_type():
    scene = generate_scene("cubby", None, np.random.default_rng(0))
    with pytest.raises(SceneConfigError, match=r"valid problem types: neutral, task"):
        make_pairs(scene, "easy", np.random.default_rng(0))


def test_paper_mix_is_the_default():
    mix = ProblemMix()
    assert mix.share("cubby", "neutral") == pytest.approx(1 / 12)
    assert mix.share("merged_cubby", "task") == pytest.approx(1 / 12)
    assert mix.share("dresser", "task") == pytest.approx(1 / 6)
    assert mix.share("tabletop", "neutral") == pytest.approx(1 / 6)
    assert sum(mix.to_dict().values()) == pytest.approx(1.0)


def test_mix_validation():
    with pytest.raises(SceneConfigError, match="must sum to 1, got 0.9"):
        ProblemMix({"cubby/neutral": 0.5, "dresser/task": 0.4})
    with pytest.raises(SceneConfigError, match="unknown scene type 'shelf'"):
        ProblemMix({"shelf/neutral": 1.0})
    with pytest.raises(SceneConfigError, match="unknown problem type 'hard'"):
        ProblemMix({"cubby/hard": 1.0})
    with pytest.raises(SceneConfigError, match=r"must lie in \[0.0"):
        ProblemMix({"cubby/neutral": 1.5, "cubby/task": -0.5})
    with pytest.raises(SceneConfigError, match="scene_type/problem_type"):
        ProblemMix({"cubby": 1.0})
    assert ProblemMix({("cubby", "task"): 1.0}).to_dict() == {"cubby/task": 1.0}


def test_mix_draw_matches_shares():
    mix = ProblemMix()
    rng = np.random.default_rng(7)
    n = 12000
    draws = [mix.draw(rng) for _ in range(n)]
    for st_, pt, share in mix.weights:
        got = sum(d == (st_, pt) for d in draws) / n
        assert abs(got - share) < 4.5 * math.sqrt(share * (1 - share) / n), (st_, pt, got, share)
    only = ProblemMix.only("dresser", "task")
    assert all(only.draw(rng) == ("dresser", "task") for _ in range(20))


def test_candidate_config_validation():
    assert CandidateConfig().neutral_noise == (-0.25, 0.25)
    with pytest.raises(SceneConfigError, match="negative range"):
        CandidateConfig(neutral_noise=(0.25, 0.0))
    with pytest.raises(SceneConfigError, match="ik_retries must be an integer >= 1"):
        CandidateConfig(ik_retries=0)


def test_one_registration_per_scene_type_read_by_everything():
    """scenes/registry.py is the one table: configs, generators, samplers and the format agree."""
    from schemas.index import SCENE_TYPES as FORMAT_SCENE_TYPES
    from scenes.config import config_class
    from scenes.registry import SCENE_TYPE_SPECS, resolve

    assert tuple(SCENE_TYPE_SPECS) == SCENE_TYPES == FORMAT_SCENE_TYPES
    for name in SCENE_TYPES:
        assert config_class(name) is resolve(name, "config") and config_class(name).scene_type == name
        assert callable(resolve(name, "generator")) and callable(resolve(name, "target_sampler"))
