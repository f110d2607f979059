"""Plain value types handed from scenes/ to the experts: scenes, candidates, pairs, problems.

Everything is numpy float64 in the robot base frame (panda_link0); poses are 4×4
``T_right_gripper_in_base``; configurations (7,) [rad]. Every type has a JSON round trip
(``to_dict`` / ``from_dict``, plain lists and numbers; floats survive JSON exactly), so no pickle
is needed anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from robot.constants import DOF, FINGER_WIDTH
from schemas.ids import DIRECTIONS, problem_id, scene_id
from scenes.config import SceneConfig, check_problem_type, check_scene_type, config_from_dict
from scenes.primitives import ARRAY_NAMES, Cuboid, Obstacles

__all__ = [
    "Region",
    "Scene",
    "Candidate",
    "ProblemPair",
    "PlanningProblem",
    "cuboid_to_dict",
    "cuboid_from_dict",
    "obstacles_to_dict",
    "obstacles_from_dict",
]


# ---- JSON helpers ------------------------------------------------------------------------------
def cuboid_to_dict(box: Cuboid) -> dict[str, list[float]]:
    return {"center": box.center.tolist(), "dims": box.dims.tolist(), "quat": box.quat.tolist()}


def cuboid_from_dict(d: dict[str, Any]) -> Cuboid:
    return Cuboid(center=d["center"], dims=d["dims"], quat=d["quat"])


def obstacles_to_dict(obstacles: Obstacles) -> dict[str, list]:
    """The contract arrays of `obstacles` as nested lists, keyed by ARRAY_NAMES."""
    return {name: getattr(obstacles, name).tolist() for name in ARRAY_NAMES}


def obstacles_from_dict(d: dict[str, Any]) -> Obstacles:
    return Obstacles(**{name: np.asarray(d[name], dtype=np.float64) for name in ARRAY_NAMES})


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.flags.writeable = False
    return a


def _config(value: Any, name: str) -> np.ndarray:
    q = _readonly(value)
    if q.shape != (DOF,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be {DOF} finite joint angles [rad], got shape {q.shape}")
    return q


def _pose(value: Any, name: str) -> np.ndarray:
    t = _readonly(value)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must be a finite 4×4 pose, got shape {t.shape}")
    return t


# ---- scene ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Region:
    """Where targets of one pocket / drawer are drawn.

    Attributes:
        name: e.g. "bottom_left" (cubby pocket) or "drawer_3".
        box: positions are uniform in this oriented box (base frame); its rotation is the fixture's
            frame that target orientations are drawn relative to.
        volume: index into ``Scene.volumes`` of the support volume of targets drawn here.
    """

    name: str
    box: Cuboid
    volume: int

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "box": cuboid_to_dict(self.box), "volume": int(self.volume)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Region":
        return cls(name=d["name"], box=cuboid_from_dict(d["box"]), volume=int(d["volume"]))


@dataclass(frozen=True, eq=False)
class Scene:
    """One generated environment.

    Attributes:
        scene_type: tabletop | cubby | merged_cubby | dresser.
        obstacles: every primitive of the scene (base frame).
        params: the generated parameters (plain JSON values), e.g. ``{"height": 0.21, "lbend": True}``;
            property tests check them against the config's ranges.
        volumes: support volumes (cubby holes after any merge, drawer interiors), base frame.
        volume_names: a name per volume.
        regions: where task targets are drawn (pockets / open drawers); empty for tabletop, whose
            targets are drawn over the table from ``params``.
        task_regions: (start region, target region) indices of task problems; None for tabletop.
        config: the config the scene was generated with.
    """

    scene_type: str
    obstacles: Obstacles
    params: dict[str, Any]
    volumes: tuple[Cuboid, ...] = ()
    volume_names: tuple[str, ...] = ()
    regions: tuple[Region, ...] = ()
    task_regions: tuple[int, int] | None = None
    config: SceneConfig | None = None

    def __post_init__(self) -> None:
        check_scene_type(self.scene_type)
        object.__setattr__(self, "volumes", tuple(self.volumes))
        object.__setattr__(self, "volume_names", tuple(self.volume_names))
        object.__setattr__(self, "regions", tuple(self.regions))
        if len(self.volume_names) != len(self.volumes):
            raise ValueError(f"{len(self.volumes)} volumes but {len(self.volume_names)} volume names")
        for r in self.regions:
            if not 0 <= r.volume < len(self.volumes):
                raise ValueError(f"region {r.name!r} refers to volume {r.volume} of {len(self.volumes)}")
        if self.task_regions is not None:
            a, b = (int(i) for i in self.task_regions)
            if not (0 <= a < len(self.regions) and 0 <= b < len(self.regions)) or a == b:
                raise ValueError(f"task_regions must be two distinct region indices, got {self.task_regions!r}")
            object.__setattr__(self, "task_regions", (a, b))

    def negative_volumes(self, volume: int) -> tuple[Cuboid, ...]:
        """Every support volume except `volume`."""
        return tuple(v for i, v in enumerate(self.volumes) if i != volume)

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_type": self.scene_type,
            "obstacles": obstacles_to_dict(self.obstacles),
            "params": self.params,
            "volumes": [cuboid_to_dict(v) for v in self.volumes],
            "volume_names": list(self.volume_names),
            "regions": [r.to_dict() for r in self.regions],
            "task_regions": None if self.task_regions is None else list(self.task_regions),
            "config": None if self.config is None else self.config.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Scene":
        return cls(
            scene_type=d["scene_type"],
            obstacles=obstacles_from_dict(d["obstacles"]),
            params=d["params"],
            volumes=tuple(cuboid_from_dict(v) for v in d["volumes"]),
            volume_names=tuple(d["volume_names"]),
            regions=tuple(Region.from_dict(r) for r in d["regions"]),
            task_regions=None if d["task_regions"] is None else tuple(d["task_regions"]),
            config=None if d.get("config") is None else config_from_dict(d["scene_type"], d["config"]),
        )


# ---- candidates and problems --------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Candidate:
    """A start or target: a collision-free configuration and its gripper pose.

    Attributes:
        config: (7,) [rad], collision-free, within the real joint limits.
        pose: T_right_gripper_in_base (4, 4) = FK(config).
        volume: the support volume the hand must end in (None for tabletop and neutral candidates).
        negative_volumes: volumes the hand must not end in (the other holes / drawers).
        kind: "task" (a task-oriented target) or "neutral" (neutral config + noise).
        region: the name of the pocket / drawer it was drawn in (None if none).
    """

    config: np.ndarray
    pose: np.ndarray
    volume: Cuboid | None = None
    negative_volumes: tuple[Cuboid, ...] = ()
    kind: str = "task"
    region: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "config", _config(self.config, "Candidate.config"))
        object.__setattr__(self, "pose", _pose(self.pose, "Candidate.pose"))
        object.__setattr__(self, "negative_volumes", tuple(self.negative_volumes))
        if self.kind not in ("task", "neutral"):
            raise ValueError(f"Candidate.kind must be 'task' or 'neutral', got {self.kind!r}")

    @property
    def position(self) -> np.ndarray:
        """Target position (3,) [m]."""
        return self.pose[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.tolist(),
            "pose": self.pose.tolist(),
            "volume": None if self.volume is None else cuboid_to_dict(self.volume),
            "negative_volumes": [cuboid_to_dict(v) for v in self.negative_volumes],
            "kind": self.kind,
            "region": self.region,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Candidate":
        return cls(
            config=d["config"],
            pose=d["pose"],
            volume=None if d.get("volume") is None else cuboid_from_dict(d["volume"]),
            negative_volumes=tuple(cuboid_from_dict(v) for v in d.get("negative_volumes", ())),
            kind=d.get("kind", "task"),
            region=d.get("region"),
        )


@dataclass(frozen=True, eq=False)
class PlanningProblem:
    """One direction of a pair: plan from `start_config` to `goal`.

    Attributes:
        start_config: (7,) [rad].
        goal: the target candidate (its pose is the target of the `right_gripper` frame).
        obstacles: the scene.
        goal_configs: (K, 7) [rad] goal configurations an expert may plan to (K ≥ 1; the first is
            ``goal.config``).
        scene_type, problem_type: tags of the dataset index.
        name: a readable name, e.g. "cubby/task/s12/p3/forward".
        start: the start candidate (pose, volume), when known.
        finger_width: opening of each finger [m] the experts plan and verify with.
    """

    start_config: np.ndarray
    goal: Candidate
    obstacles: Obstacles
    goal_configs: np.ndarray | None = None
    scene_type: str = "tabletop"
    problem_type: str = "task"
    name: str = ""
    start: Candidate | None = None
    finger_width: float = FINGER_WIDTH

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_config", _config(self.start_config, "PlanningProblem.start_config"))
        gc = self.goal.config[None] if self.goal_configs is None else self.goal_configs
        gc = _readonly(gc)
        if gc.ndim != 2 or gc.shape[1] != DOF or gc.shape[0] < 1 or not np.all(np.isfinite(gc)):
            raise ValueError(f"PlanningProblem.goal_configs must have shape (K ≥ 1, {DOF}), got {gc.shape}")
        object.__setattr__(self, "goal_configs", gc)
        check_scene_type(self.scene_type)
        check_problem_type(self.problem_type)

    @property
    def target_pose(self) -> np.ndarray:
        """T_right_gripper_in_base (4, 4) of the goal."""
        return self.goal.pose

    def to_dict(self) -> dict[str, Any]:
        return {
            "start_config": self.start_config.tolist(),
            "goal": self.goal.to_dict(),
            "obstacles": obstacles_to_dict(self.obstacles),
            "goal_configs": self.goal_configs.tolist(),
            "scene_type": self.scene_type,
            "problem_type": self.problem_type,
            "name": self.name,
            "start": None if self.start is None else self.start.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PlanningProblem":
        return cls(
            start_config=d["start_config"],
            goal=Candidate.from_dict(d["goal"]),
            obstacles=obstacles_from_dict(d["obstacles"]),
            goal_configs=d.get("goal_configs"),
            scene_type=d.get("scene_type", "tabletop"),
            problem_type=d.get("problem_type", "task"),
            name=d.get("name", ""),
            start=None if d.get("start") is None else Candidate.from_dict(d["start"]),
        )


def _check_direction(direction: str) -> str:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    return direction


@dataclass(frozen=True, eq=False)
class ProblemPair:
    """A start/target pair of one scene; the expert plans it forward (start → goal) and backward.

    ``problem_id(direction, expert)`` is the stable id of the dataset index, a function of
    (job_seed, scene_index, pair_index, direction, expert) only.
    """

    job_seed: int
    scene_index: int
    pair_index: int
    scene_type: str
    problem_type: str
    obstacles: Obstacles
    start: Candidate
    goal: Candidate
    finger_width: float = FINGER_WIDTH  # [m] per finger, passed on to both directions' problems

    def __post_init__(self) -> None:
        check_scene_type(self.scene_type)
        check_problem_type(self.problem_type)
        for name in ("job_seed", "scene_index", "pair_index"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"ProblemPair.{name} must be an integer >= 0, got {v!r}")
            object.__setattr__(self, name, int(v))

    @property
    def scene_id(self) -> int:
        return scene_id(self.job_seed, self.scene_index)

    def problem_id(self, direction: str, expert: str) -> int:
        return problem_id(self.job_seed, self.scene_index, self.pair_index, direction, expert)

    def problem(self, direction: str) -> PlanningProblem:
        """The planning problem of one direction: "forward" start → goal, "backward" goal → start."""
        _check_direction(direction)
        a, b = (self.start, self.goal) if direction == "forward" else (self.goal, self.start)
        return PlanningProblem(
            start_config=a.config,
            goal=b,
            obstacles=self.obstacles,
            goal_configs=b.config[None],
            scene_type=self.scene_type,
            problem_type=self.problem_type,
            name=f"{self.scene_type}/{self.problem_type}/j{self.job_seed}/s{self.scene_index}/p{self.pair_index}/{direction}",
            start=a,
            finger_width=self.finger_width,
        )

    def direction(self, direction: str) -> PlanningProblem:
        """Alias of :meth:`problem` (the name used in docs/architecture.md)."""
        return self.problem(direction)

    def to_dict(self) -> dict[str, Any]:
        return {
            "job_seed": self.job_seed,
            "scene_index": self.scene_index,
            "pair_index": self.pair_index,
            "scene_type": self.scene_type,
            "problem_type": self.problem_type,
            "obstacles": obstacles_to_dict(self.obstacles),
            "start": self.start.to_dict(),
            "goal": self.goal.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ProblemPair":
        return cls(
            job_seed=int(d["job_seed"]),
            scene_index=int(d["scene_index"]),
            pair_index=int(d["pair_index"]),
            scene_type=d["scene_type"],
            problem_type=d["problem_type"],
            obstacles=obstacles_from_dict(d["obstacles"]),
            start=Candidate.from_dict(d["start"]),
            goal=Candidate.from_dict(d["goal"]),
        )
