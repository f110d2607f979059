"""Typed, self-validating configs of the scene generators, registered by scene type name.

Every range field is a ``(low, high)`` pair of a uniform draw ``U(low, high)``; lengths in metres,
angles in radians, all in the robot base frame (panda_link0 at the origin, z up, x forward).
The defaults are the reference code's ranges (``ranges="reference"``); ``ranges="paper"`` applies
the appendix-E wording where it differs (see docs/scenes.md for the table of differences).

Pick a config by name::

    cfg = scene_config("cubby", ranges="paper", yaw=(-0.5, 0.5))

and the paper's problem mix with :class:`ProblemMix` (its default).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from scenes.exceptions import SceneConfigError
from scenes.registry import SCENE_TYPE_NAMES, SCENE_TYPE_SPECS, resolve

__all__ = [
    "SCENE_TYPES",
    "PROBLEM_TYPES",
    "MAX_CUBOIDS",
    "MAX_CYLINDERS",
    "RANGE_PRESETS",
    "SceneConfig",
    "TabletopConfig",
    "CubbyConfig",
    "MergedCubbyConfig",
    "DresserConfig",
    "CandidateConfig",
    "ProblemMix",
    "config_class",
    "scene_config",
    "config_from_dict",
    "check_scene_type",
    "check_problem_type",
]

PROBLEM_TYPES = ("neutral", "task")

#: Scenes with this many cuboids or cylinders (or more) are rejected, as in the reference.
MAX_CUBOIDS = 40
MAX_CYLINDERS = 40
RANGE_PRESETS = ("reference", "paper")

Range = tuple[float, float]


def _is_pair(value: Any) -> bool:
    return isinstance(value, (tuple, list)) and len(value) == 2 and all(
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in value
    )


def _check_range(owner: str, name: str, value: Any, *, lo: float | None = None, hi: float | None = None) -> Range:
    if not _is_pair(value):
        raise SceneConfigError(f"{owner}.{name} must be a (low, high) pair of numbers, got {value!r}")
    a, b = float(value[0]), float(value[1])
    if not (math.isfinite(a) and math.isfinite(b)):
        raise SceneConfigError(f"{owner}.{name} must be finite, got {value!r}")
    if b < a:
        raise SceneConfigError(f"{owner}.{name} is a negative range (high < low): got {value!r}")
    if lo is not None and a < lo:
        raise SceneConfigError(f"{owner}.{name} must lie within [{lo}, {hi if hi is not None else 'inf'}], got {value!r}")
    if hi is not None and b > hi:
        raise SceneConfigError(f"{owner}.{name} must lie within [{lo if lo is not None else '-inf'}, {hi}], got {value!r}")
    return (a, b)


def _check_number(owner: str, name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
                  strict_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SceneConfigError(f"{owner}.{name} must be a number, got {value!r}")
    v = float(value)
    bad = not math.isfinite(v)
    if lo is not None:
        bad |= v <= lo if strict_lo else v < lo
    if hi is not None:
        bad |= v > hi
    if bad:
        left = "(" if strict_lo else "["
        raise SceneConfigError(
            f"{owner}.{name} must lie in {left}{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}], got {value!r}"
        )
    return v


def _check_int(owner: str, name: str, value: Any, *, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise SceneConfigError(f"{owner}.{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class SceneConfig:
    """Base of the per-type configs: validates every ``(low, high)`` field in ``__post_init__``.

    Subclasses declare ``scene_type``, ``_bounds`` (field -> (min, max) allowed for ranges and
    numbers; None = unbounded) and ``_paper`` (the overrides of the ``"paper"`` preset).
    """

    scene_type: ClassVar[str] = ""
    _bounds: ClassVar[Mapping[str, tuple[float | None, float | None]]] = MappingProxyType({})
    _paper: ClassVar[Mapping[str, Any]] = MappingProxyType({})

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            lo, hi = self._bounds.get(f.name, (None, None))
            if isinstance(f.default, tuple) and len(f.default) == 2:
                object.__setattr__(self, f.name, _check_range(owner, f.name, value, lo=lo, hi=hi))
            elif isinstance(f.default, bool):
                if not isinstance(value, bool):
                    raise SceneConfigError(f"{owner}.{f.name} must be true or false, got {value!r}")
            elif isinstance(f.default, int):
                object.__setattr__(self, f.name, _check_int(owner, f.name, value, lo=int(lo or 0)))
            elif isinstance(f.default, float):
                object.__setattr__(self, f.name, _check_number(owner, f.name, value, lo=lo, hi=hi))
        self._validate()

    def _validate(self) -> None:
        """Cross-field checks of a subclass (raise SceneConfigError)."""

    @classmethod
    def preset(cls, ranges: str = "reference", **overrides: Any) -> "SceneConfig":
        """The config of a range preset ("reference" or "paper"), with field overrides applied."""
        if ranges not in RANGE_PRESETS:
            raise SceneConfigError(f"unknown ranges preset {ranges!r}; valid presets: {', '.join(RANGE_PRESETS)}")
        values = dict(cls._paper) if ranges == "paper" else {}
        values.update(overrides)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise SceneConfigError(
                f"unknown {cls.__name__} field(s) {', '.join(unknown)}; valid fields: {', '.join(sorted(names))}"
            )
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the fields (ranges as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


_PI = math.pi


@dataclass(frozen=True)
class TabletopConfig(SceneConfig):
    """Tabletop: a front table (optionally an L-bend side table), the robot's mount table, objects.

    Table boxes span z from ``table_bottom_z`` to the table height h (h = 0 with probability
    ``p_height_zero``, else U(``height``)). The front table spans x in [U(front_x_min), U(front_x_max)]
    and y in [y_min, U(front_y_max)], with y_min = U(front_y_min_lbend) when an L-bend is drawn
    (probability ``p_lbend``) else U(front_y_min). The side table spans y in [y_min, U(side_y_max)]
    and x in [x_max − U(side_x_extent), x_max] with x_max = the front table's minimum x. Objects stand
    on the task region: the front table's x extent and the fraction U(task_fraction) of its y extent
    starting at y_min.
    """

    scene_type: ClassVar[str] = "tabletop"

    p_height_zero: float = 0.35
    height: Range = (0.0, 0.4)
    table_bottom_z: float = -0.02
    front_x_min: Range = (0.275, 0.375)
    front_x_max: Range = (1.275, 1.375)
    front_y_max: Range = (1.5, 1.65)
    front_y_min: Range = (-0.75, -0.55)
    p_lbend: float = 0.5
    front_y_min_lbend: Range = (-1.0, -0.75)
    side_y_max: Range = (-0.325, -0.275)
    side_x_extent: Range = (0.0, 1.375)
    task_fraction: Range = (0.55, 0.65)
    #: The robot's mount table, a box under the base: x, y extents [m] and its top z [m].
    mount_x: Range = (-0.25, 0.25)
    mount_y: Range = (-0.25, 0.25)
    mount_top_z: float = -0.065
    #: Number of objects, inclusive integer bounds (the reference: 3–14; the paper: 3–15).
    num_objects: Range = (3, 14)
    p_cylinder: float = 0.3
    #: Box side length / cylinder radius [m]; the upper end is also capped by the free clearance.
    object_size: Range = (0.05, 0.15)
    object_height: Range = (0.05, 0.35)
    box_yaw: Range = (0.0, _PI / 2)
    #: An object's centre is at least this far [m] from every other object and from the table edge.
    min_clearance: float = 0.05
    #: Draws per object before giving up on placing it.
    placement_attempts: int = 200
    #: Target positions within this distance [m] of an object's footprint are lifted onto its top.
    target_lift_distance: float = 0.01
    #: Target height above the surface: low + (high − low)·(1 − √U) [m].
    target_height: Range = (0.01, 0.12)
    target_roll: Range = (3 * _PI / 4, 5 * _PI / 4)
    target_pitch: Range = (-_PI / 8, _PI / 8)
    target_yaw: Range = (-_PI / 2, _PI / 2)

    _bounds: ClassVar[Mapping[str, tuple[float | None, float | None]]] = MappingProxyType(
        {
            "p_height_zero": (0.0, 1.0),
            "p_lbend": (0.0, 1.0),
            "p_cylinder": (0.0, 1.0),
            "height": (0.0, None),
            "task_fraction": (0.0, 1.0),
            "side_x_extent": (0.0, None),
            "num_objects": (0.0, None),
            "object_size": (0.0, None),
            "object_height": (0.0, None),
            "min_clearance": (0.0, None),
            "target_lift_distance": (0.0, None),
            "target_height": (0.0, None),
            "placement_attempts": (1, None),
        }
    )
    _paper: ClassVar[Mapping[str, Any]] = MappingProxyType({"num_objects": (3, 15)})

    def _validate(self) -> None:
        if self.num_objects != (int(self.num_objects[0]), int(self.num_objects[1])):
            raise SceneConfigError(f"TabletopConfig.num_objects must be integers, got {self.num_objects!r}")
        if self.front_x_min[1] >= self.front_x_max[0]:
            raise SceneConfigError(
                f"TabletopConfig.front_x_min {self.front_x_min!r} must lie below front_x_max {self.front_x_max!r}"
            )
        if max(self.front_y_min[1], self.front_y_min_lbend[1]) >= self.front_y_max[0]:
            raise SceneConfigError("TabletopConfig.front_y_min(_lbend) must lie below front_y_max")
        if self.front_y_min_lbend[1] >= self.side_y_max[0]:
            raise SceneConfigError(
                f"TabletopConfig.front_y_min_lbend {self.front_y_min_lbend!r} must lie below side_y_max {self.side_y_max!r}"
            )
        if self.object_size[0] <= 0 or self.object_height[0] <= 0:
            raise SceneConfigError("TabletopConfig.object_size and object_height must be > 0")


@dataclass(frozen=True)
class CubbyConfig(SceneConfig):
    """A 2×2 cubby (7 boxes): edges drawn independently, in the cubby's own frame before the yaw.

    ``left_y`` / ``right_y`` are the outer y of the side walls, ``bottom_z`` / ``top_z`` the outer z
    of the bottom and top, ``front_x`` the open front, ``depth`` = back − front; the shelf's
    centre z is U(shelf_z), the centre wall's centre y is U(centre_y); all walls are U(thickness)
    thick; the whole fixture is then yawed by U(yaw) about its vertical centre axis. Pockets open
    towards −x (towards the robot).
    """

    scene_type: ClassVar[str] = "cubby"

    left_y: Range = (0.6, 0.8)
    right_y: Range = (-0.8, -0.6)
    bottom_z: Range = (0.1, 0.3)
    top_z: Range = (0.6, 0.8)
    front_x: Range = (0.45, 0.65)
    depth: Range = (0.15, 0.55)
    shelf_z: Range = (0.35, 0.55)
    centre_y: Range = (-0.1, 0.1)
    thickness: Range = (0.01, 0.03)
    yaw: Range = (-_PI / 18, _PI / 18)
    #: Target approach axis (z) is (cos θ, sin θ, 0) in the cubby frame, θ ~ U(target_theta).
    target_theta: Range = (-_PI / 4, _PI / 4)
    #: Target positions are uniform in the pocket shrunk by this margin [m] on every side.
    target_margin: float = 0.0

    _bounds: ClassVar[Mapping[str, tuple[float | None, float | None]]] = MappingProxyType(
        {
            "left_y": (0.0, None),
            "right_y": (None, 0.0),
            "depth": (0.0, None),
            "thickness": (0.0, None),
            "yaw": (-_PI, _PI),
            "target_margin": (0.0, None),
        }
    )
    _paper: ClassVar[Mapping[str, Any]] = MappingProxyType(
        {
            # 120–160 cm wide (left − right), 20–35 cm deep, 30–60 cm tall (top − bottom),
            # walls 1–2 cm, up to 40° of yaw.
            "top_z": (0.6, 0.7),
            "depth": (0.2, 0.35),
            "thickness": (0.01, 0.02),
            "yaw": (-math.radians(40.0), math.radians(40.0)),
        }
    )

    def _validate(self) -> None:
        name = type(self).__name__
        if not self.bottom_z[1] < self.shelf_z[0] <= self.shelf_z[1] < self.top_z[0]:
            raise SceneConfigError(
                f"{name}: need bottom_z {self.bottom_z!r} < shelf_z {self.shelf_z!r} < top_z {self.top_z!r}"
            )
        if not self.right_y[1] < self.centre_y[0] <= self.centre_y[1] < self.left_y[0]:
            raise SceneConfigError(
                f"{name}: need right_y {self.right_y!r} < centre_y {self.centre_y!r} < left_y {self.left_y!r}"
            )
        if self.thickness[0] <= 0 or self.depth[0] <= self.thickness[1]:
            raise SceneConfigError(f"{name}: thickness must be > 0 and depth {self.depth!r} larger than it")


@dataclass(frozen=True)
class MergedCubbyConfig(CubbyConfig):
    """The cubby with the wall(s) between the chosen start and target pockets removed.

    Same-row pockets lose the centre wall, same-column pockets the shelf, diagonal pockets both
    (the walls are single boxes, so removing one merges a whole row or column).
    """

    scene_type: ClassVar[str] = "merged_cubby"


@dataclass(frozen=True)
class DresserConfig(SceneConfig):
    """A dresser on the ground, facing the robot, with drawers from a recursive split; two open.

    The dresser's frame: origin at the centre of its footprint on the ground, x along its width,
    y along its depth with drawers sliding out towards +y, z up; it is placed at
    (U(x), U(y), 0) with yaw U(yaw) (yaw π/2 makes +y point to −x, towards the robot).
    Thicknesses follow the reference code: walls 1 cm, drawer faces 1.9 cm, drawer walls 0.4 cm
    (the appendix's sentence swaps the last two).
    """

    scene_type: ClassVar[str] = "dresser"

    width: Range = (0.8, 1.2)
    depth: Range = (0.2, 0.4)
    height: Range = (0.55, 0.85)
    x: Range = (0.55, 0.75)
    y: Range = (-0.1, 0.1)
    yaw: Range = (_PI / 2 - _PI / 3, _PI / 2 + _PI / 3)
    wall_thickness: float = 0.01
    face_thickness: float = 0.019
    drawer_wall_thickness: float = 0.004
    #: Drawer depth (face included) as a fraction of the dresser's depth.
    drawer_depth_fraction: float = 0.9
    #: Clearance [m] between a drawer's body and its cell on each side.
    drawer_clearance: float = 0.002
    #: Split probability at the top level, multiplied by split_decay at every level.
    p_split: float = 0.7
    split_decay: float = 0.8
    #: A cell whose width and height are both below this [m] is never split.
    min_split_size: float = 0.3
    #: The split position, as a fraction of the cell's extent along the split direction.
    split_fraction: Range = (0.3, 0.7)
    min_drawers: int = 2
    #: Draws of the drawer layout until it has at least min_drawers drawers.
    layout_attempts: int = 100
    #: The start drawer opens fully; the target drawer by this fraction of its full travel.
    target_open_fraction: Range = (0.6, 1.0)
    #: Target x-axis is (cos θ, sin θ, 0) in the dresser frame, θ ~ U(target_theta); z points down.
    target_theta: Range = (-_PI / 4, _PI / 4)
    #: Targets lie at least this far [m] inside the open drawer's interior (horizontally).
    target_margin: float = 0.05
    #: Target depth below the drawer's rim [m] ("at least 5 cm inside"), and the least height
    #: above its floor [m].
    target_depth: Range = (0.05, 0.10)
    target_min_height: float = 0.02

    _bounds: ClassVar[Mapping[str, tuple[float | None, float | None]]] = MappingProxyType(
        {
            "width": (0.0, None),
            "depth": (0.0, None),
            "height": (0.0, None),
            "wall_thickness": (0.0, None),
            "face_thickness": (0.0, None),
            "drawer_wall_thickness": (0.0, None),
            "drawer_depth_fraction": (0.0, 1.0),
            "drawer_clearance": (0.0, None),
            "p_split": (0.0, 1.0),
            "split_decay": (0.0, 1.0),
            "min_split_size": (0.0, None),
            "split_fraction": (0.0, 1.0),
            "min_drawers": (1, None),
            "layout_attempts": (1, None),
            "target_open_fraction": (0.0, 1.0),
            "target_margin": (0.0, None),
            "target_depth": (0.0, None),
            "target_min_height": (0.0, None),
        }
    )
    _paper: ClassVar[Mapping[str, Any]] = MappingProxyType({})

    def _validate(self) -> None:
        if self.width[0] <= 2 * self.wall_thickness or self.height[0] <= 2 * self.wall_thickness:
            raise SceneConfigError("DresserConfig: width and height must exceed two wall thicknesses")
        if not 0.0 < self.split_fraction[0]:
            raise SceneConfigError(f"DresserConfig.split_fraction must lie in (0, 1), got {self.split_fraction!r}")
        if self.drawer_depth_fraction <= 0:
            raise SceneConfigError("DresserConfig.drawer_depth_fraction must be > 0")


#: How a task candidate's IK solution is chosen (CandidateConfig.ik_rule).
IK_RULES = ("posture", "random")


@dataclass(frozen=True)
class CandidateConfig:
    """How start/target candidates are drawn (all scene types).

    Neutral candidates are NEUTRAL_CONFIG + U(neutral_noise) per joint, clipped to the real joint
    limits. The reference draws U(0, 0.25) (one-sided, a known flaw); the default is symmetric.
    """

    neutral_noise: Range = (-0.25, 0.25)
    #: Which IK solution a task candidate gets: "posture" (the collision-free solution nearest
    #: NEUTRAL_CONFIG in robot.ik.POSTURE_WEIGHTS' metric over an even q7 sweep of `ik_q7_samples`
    #: values; docs/scenes.md) or "random" (the first free one over random q7 draws and a random
    #: branch order, at most `ik_retries` draws: the behaviour before issue 14).
    ik_rule: str = "posture"
    #: q7 values of the posture rule's sweep.
    ik_q7_samples: int = 64
    #: Posture rule: a sampled target T and its twin T·Rz(π) about the approach axis are the same
    #: parallel-gripper grasp (experts.grasp); the candidate takes the twin whose free IK solution
    #: is nearer NEUTRAL_CONFIG (so the hand needs less yaw from the neutral posture).
    symmetric_grasp: bool = True
    #: q7 draws per target pose in collision-free IK ("random" rule).
    ik_retries: int = 1000
    #: Target poses (or neutral configs) drawn per round, and the most rounds per candidate set.
    batch: int = 16
    max_rounds: int = 12
    #: Re-check every candidate configuration with the full checker ensemble (pybullet + FCL).
    verify_with_ensemble: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "neutral_noise", _check_range("CandidateConfig", "neutral_noise", self.neutral_noise)
        )
        for name in ("ik_retries", "batch", "max_rounds"):
            object.__setattr__(self, name, _check_int("CandidateConfig", name, getattr(self, name), lo=1))
        object.__setattr__(self, "ik_q7_samples", _check_int("CandidateConfig", "ik_q7_samples", self.ik_q7_samples, lo=2))
        if self.ik_rule not in IK_RULES:
            raise SceneConfigError(f"CandidateConfig.ik_rule must be one of {', '.join(IK_RULES)}, got {self.ik_rule!r}")
        if not isinstance(self.symmetric_grasp, bool):
            raise SceneConfigError(f"CandidateConfig.symmetric_grasp must be a bool, got {self.symmetric_grasp!r}")
        if not isinstance(self.verify_with_ensemble, bool):
            raise SceneConfigError(f"CandidateConfig.verify_with_ensemble must be a bool, got {self.verify_with_ensemble!r}")

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


#: The registered scene types (scenes/registry.py holds each type's one registration).
SCENE_TYPES: tuple[str, ...] = SCENE_TYPE_NAMES


def check_scene_type(scene_type: Any) -> str:
    """`scene_type` if it is a registered name, else SceneConfigError listing the valid names."""
    if scene_type not in SCENE_TYPE_SPECS:
        raise SceneConfigError(f"unknown scene type {scene_type!r}; valid scene types: {', '.join(SCENE_TYPES)}")
    return scene_type


def check_problem_type(problem_type: Any) -> str:
    """`problem_type` if it is "neutral" or "task", else SceneConfigError."""
    if problem_type not in PROBLEM_TYPES:
        raise SceneConfigError(
            f"unknown problem type {problem_type!r}; valid problem types: {', '.join(PROBLEM_TYPES)}"
        )
    return problem_type


def config_class(scene_type: str) -> type[SceneConfig]:
    """The config class registered under `scene_type`."""
    return resolve(check_scene_type(scene_type), "config")


def scene_config(scene_type: str, ranges: str = "reference", **overrides: Any) -> SceneConfig:
    """The config of `scene_type` for a range preset ("reference" | "paper") with overrides."""
    return config_class(scene_type).preset(ranges, **overrides)


def config_from_dict(scene_type: str, values: Mapping[str, Any] | None = None) -> SceneConfig:
    """A config from a plain mapping (as read from YAML/JSON); the key "ranges" picks the preset."""
    values = dict(values or {})
    ranges = values.pop("ranges", "reference")
    return scene_config(scene_type, ranges, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()})


def _paper_mix() -> tuple[tuple[str, str, float], ...]:
    return (
        ("cubby", "neutral", 1 / 12),
        ("cubby", "task", 1 / 12),
        ("merged_cubby", "neutral", 1 / 12),
        ("merged_cubby", "task", 1 / 12),
        ("dresser", "neutral", 1 / 6),
        ("dresser", "task", 1 / 6),
        ("tabletop", "neutral", 1 / 6),
        ("tabletop", "task", 1 / 6),
    )


@dataclass(frozen=True)
class ProblemMix:
    """Share of scenes per (scene type, problem type); the default is the paper's mix.

    ``weights`` is a tuple of (scene_type, problem_type, share) or a mapping
    ``{"cubby/neutral": share, ...}`` (also ``{("cubby", "neutral"): share}``); shares are ≥ 0
    and sum to 1 (within 1e-6). Entries left out have share 0.
    """

    weights: tuple[tuple[str, str, float], ...] = field(default_factory=_paper_mix)

    def __post_init__(self) -> None:
        w = self.weights
        if isinstance(w, Mapping):
            items = []
            for key, share in w.items():
                if isinstance(key, str):
                    parts = key.split("/")
                    if len(parts) != 2:
                        raise SceneConfigError(
                            f"ProblemMix key {key!r} must read 'scene_type/problem_type', e.g. 'cubby/neutral'"
                        )
                    key = tuple(parts)
                items.append((key[0], key[1], share))
            w = tuple(items)
        out = []
        seen = set()
        for entry in w:
            if len(entry) != 3:
                raise SceneConfigError(f"ProblemMix entries are (scene_type, problem_type, share), got {entry!r}")
            st, pt, share = entry
            check_scene_type(st)
            check_problem_type(pt)
            share = _check_number("ProblemMix", f"{st}/{pt}", share, lo=0.0)
            if (st, pt) in seen:
                raise SceneConfigError(f"ProblemMix lists {st}/{pt} twice")
            seen.add((st, pt))
            out.append((st, pt, share))
        total = sum(s for _, _, s in out)
        if not out or abs(total - 1.0) > 1e-6:
            raise SceneConfigError(f"ProblemMix shares must sum to 1, got {total!r}")
        object.__setattr__(self, "weights", tuple(out))

    @classmethod
    def only(cls, scene_type: str, problem_type: str | None = None) -> "ProblemMix":
        """A mix of one scene type (both problem types evenly, or only `problem_type`)."""
        types = PROBLEM_TYPES if problem_type is None else (problem_type,)
        return cls(tuple((scene_type, t, 1.0 / len(types)) for t in types))

    def draw(self, rng: np.random.Generator) -> tuple[str, str]:
        """One (scene_type, problem_type) drawn by share (a single rng.random() call)."""
        shares = np.array([s for _, _, s in self.weights])
        cum = np.cumsum(shares / shares.sum())
        i = int(np.searchsorted(cum, rng.random(), side="right"))
        i = min(i, len(self.weights) - 1)
        while shares[i] == 0:  # never return a zero-share entry (only reachable by rounding)
            i -= 1
        return self.weights[i][0], self.weights[i][1]

    def share(self, scene_type: str, problem_type: str) -> float:
        for st, pt, s in self.weights:
            if (st, pt) == (scene_type, problem_type):
                return s
        return 0.0

    def to_dict(self) -> dict[str, float]:
        return {f"{st}/{pt}": s for st, pt, s in self.weights}
