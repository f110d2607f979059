"""The `mpigen plan` problem file: load (validated against schemas/problem_file.schema.json) and export.

A file holds ``{"problems": [...]}``; each problem has a name, cuboids, cylinders, a start
configuration and a goal given as one configuration, several configurations (any of them) or a
`right_gripper` pose, optionally with a support volume and negative volumes. See schemas/SCHEMA.md.

Conventions users bring are accepted under explicit names (:data:`SPELLINGS`): orientations as
``quat`` / ``quat_wxyz`` (w, x, y, z) or ``quat_xyzw`` (x, y, z, w); boxes as ``dims`` (full side
lengths) or ``half_extents``; cylinders (axis = local z) with ``height`` or ``length``. Two spellings
of one quantity in one object are rejected. ``finger_width`` (m per finger, 0–0.04, default 0.025)
may be given for the whole file and per problem (the problem's wins).

A malformed file raises :class:`experts.exceptions.ProblemFileError` (a UsageError: the CLI prints
it on one line and exits 2) whose message names the problem and the field, e.g.
``problem 'shelf-3' (problems[2]): goal.pose.quat: [1, 0, 0] is too short``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experts.exceptions import ProblemFileError
from robot.constants import FINGER_WIDTH
from robot.kinematics import eef_pose
from robot.primitives import Cuboid, Cylinder, Obstacles
from robot.transforms import make_pose, matrix_to_quat, quat_to_matrix

SCHEMA_NAME = "problem_file.schema.json"
GOAL_KINDS = ("config", "configs", "pose")

#: Accepted spellings of one quantity (at most one per object): orientation, box size, cylinder extent.
QUAT_KEYS = ("quat", "quat_wxyz", "quat_xyzw")
BOX_SIZE_KEYS = ("dims", "half_extents")
CYLINDER_LENGTH_KEYS = ("height", "length")
SPELLINGS: tuple[tuple[str, ...], ...] = (QUAT_KEYS, BOX_SIZE_KEYS, CYLINDER_LENGTH_KEYS)
_MEANING = {
    "quat": "(w, x, y, z)", "quat_wxyz": "(w, x, y, z)", "quat_xyzw": "(x, y, z, w)",
    "dims": "full side lengths", "half_extents": "half side lengths",
    "height": "extent along the local z axis", "length": "extent along the local z axis",
}


def load_schema() -> dict[str, Any]:
    """The JSON Schema of the problem file (shipped in the schemas package)."""
    # The file sits in the top-level `schemas` package next to `experts`; it is located by path so a
    # `tests/schemas` folder on sys.path (pytest's rootdir insertion) cannot shadow the package.
    return json.loads((Path(__file__).resolve().parents[1] / "schemas" / SCHEMA_NAME).read_text())


@dataclass(frozen=True, eq=False)
class UserGoal:
    """A goal from a problem file.

    Attributes:
        kind: "config", "configs" or "pose".
        config: (7,) [rad] the first goal configuration (None for a pose goal).
        pose: T_right_gripper_in_base (4, 4): the given pose, or FK of the first configuration.
        volume: support volume the hand must end in, or None.
        negative_volumes: volumes the hand must not end in.
    """

    kind: str
    config: np.ndarray | None
    pose: np.ndarray
    volume: Cuboid | None = None
    negative_volumes: tuple[Cuboid, ...] = ()


@dataclass(frozen=True, eq=False)
class UserProblem:
    """One problem of a file, shaped like scenes.problem.PlanningProblem (the experts accept both).

    Attributes:
        name: the problem's name.
        start_config: (7,) [rad].
        goal: :class:`UserGoal`.
        obstacles: robot.primitives.Obstacles.
        goal_configs: (K, 7) [rad]; K = 0 for a pose goal (the expert solves IK).
        target_from_configs: True for a "configs" goal: the target pose is the FK of the goal
            configuration the trajectory ends nearest to (see experts.verify.target_pose_for).
        finger_width: opening of each finger [m] the problem is planned and checked with.
    """

    name: str
    start_config: np.ndarray
    goal: UserGoal
    obstacles: Obstacles
    goal_configs: np.ndarray
    scene_type: str = "tabletop"
    problem_type: str = "task"
    finger_width: float = FINGER_WIDTH

    @property
    def target_from_configs(self) -> bool:
        return self.goal.kind == "configs"

    @property
    def exact_goal_config(self) -> bool:
        """A configuration goal: the path must end at one of the given configurations (no IK)."""
        return self.goal.kind in ("config", "configs")

    @property
    def target_pose(self) -> np.ndarray:
        return self.goal.pose


def _where(index: int, raw: Any) -> str:
    name = raw.get("name") if isinstance(raw, dict) else None
    return f"problem {name!r} (problems[{index}])" if isinstance(name, str) else f"problems[{index}]"


def _field_path(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _schema_message(error) -> str:
    """A short message for a jsonschema error (oneOf of the goal and of the spellings spelled out)."""
    if error.validator == "oneOf" and isinstance(error.instance, dict):
        options = {k for alt in error.validator_value if isinstance(alt, dict) for k in alt.get("required", ())}
        for keys in (GOAL_KINDS, *SPELLINGS):
            if options != set(keys):
                continue
            present = [k for k in keys if k in error.instance]
            if not present:
                return f"needs one of {', '.join(keys)}"
            if len(present) > 1:
                return f"has {', '.join(present)}: give exactly one of {', '.join(keys)}"
    if error.validator == "additionalProperties":
        return error.message.replace("Additional properties are not allowed", "unknown field(s)")
    msg = error.message
    return msg if len(msg) <= 160 else msg[:157] + "..."


def _object_paths(raw: dict):
    """(field path, object) of every cuboid, cylinder, goal pose and goal volume of a raw problem."""
    for group in ("cuboids", "cylinders"):
        items = raw.get(group)
        if isinstance(items, list):
            yield from ((f"{group}[{i}]", o) for i, o in enumerate(items) if isinstance(o, dict))
    goal = raw.get("goal")
    if isinstance(goal, dict):
        for key in ("pose", "volume"):
            if isinstance(goal.get(key), dict):
                yield f"goal.{key}", goal[key]
        if isinstance(goal.get("negative_volumes"), list):
            yield from ((f"goal.negative_volumes[{i}]", o) for i, o in enumerate(goal["negative_volumes"]) if isinstance(o, dict))


def check_spellings(doc: Any) -> None:
    """Raise ProblemFileError on one line when an object gives two spellings of one quantity
    (e.g. both ``dims`` and ``half_extents``), naming the problem, the object and what each means."""
    problems = doc.get("problems") if isinstance(doc, dict) else None
    if not isinstance(problems, list):
        return
    for index, raw in enumerate(problems):
        if not isinstance(raw, dict):
            continue
        for path, obj in _object_paths(raw):
            for keys in SPELLINGS:
                present = [k for k in keys if k in obj]
                if len(present) > 1:
                    both = " and ".join(f"{k} {_MEANING[k]}" for k in present)
                    raise ProblemFileError(f"{_where(index, raw)}: {path}: ambiguous, has {both}: give only one")


def validate_document(doc: Any) -> None:
    """Raise ProblemFileError naming the problem and field of the first schema violation (two
    spellings of one quantity first, see :func:`check_spellings`)."""
    import jsonschema

    check_spellings(doc)
    validator = jsonschema.Draft202012Validator(load_schema())
    errors = list(validator.iter_errors(doc))
    if not errors:
        return
    # report the error of the first problem (by index), the deepest one there
    def key(e):
        path = list(e.absolute_path)
        idx = path[1] if len(path) > 1 and path[0] == "problems" and isinstance(path[1], int) else -1
        return (idx, -len(path))

    error = min(errors, key=key)
    path = list(error.absolute_path)
    if len(path) >= 2 and path[0] == "problems" and isinstance(path[1], int):
        where = _where(path[1], doc["problems"][path[1]])
        raise ProblemFileError(f"{where}: {_field_path(path[2:])}: {_schema_message(error)}")
    raise ProblemFileError(f"problem file: {_field_path(path)}: {_schema_message(error)}")


def _quat(values, where: str, field_name: str) -> np.ndarray:
    q = np.asarray(values if values is not None else [1.0, 0.0, 0.0, 0.0], dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ProblemFileError(f"{where}: {field_name}: quaternion must be non-zero and finite, got {list(q)}")
    return q / n


def _orientation(d: dict, where: str, name: str) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of an object from whichever of QUAT_KEYS it gives (identity if none)."""
    if "quat_xyzw" in d:
        x, y, z, w = _quat(d["quat_xyzw"], where, f"{name}.quat_xyzw")
        return np.array([w, x, y, z])
    key = "quat_wxyz" if "quat_wxyz" in d else "quat"
    return _quat(d.get(key), where, f"{name}.{key}")


def _finite(values, where: str, field_name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ProblemFileError(f"{where}: {field_name}: values must be finite, got {a.tolist()}")
    return a


def _cuboid(d: dict, where: str, name: str) -> Cuboid:
    if "half_extents" in d:
        dims = 2.0 * _finite(d["half_extents"], where, f"{name}.half_extents")
    else:
        dims = _finite(d["dims"], where, f"{name}.dims")
    return Cuboid(center=_finite(d["center"], where, f"{name}.center"), dims=dims, quat=_orientation(d, where, name))


def _problem(index: int, raw: dict, finger_width: float = FINGER_WIDTH) -> UserProblem:
    where = _where(index, raw)
    prims: list = [_cuboid(c, where, f"cuboids[{i}]") for i, c in enumerate(raw.get("cuboids", []))]
    for i, c in enumerate(raw.get("cylinders", [])):
        prims.append(
            Cylinder(
                center=_finite(c["center"], where, f"cylinders[{i}].center"),
                radius=float(c["radius"]),
                height=float(c["length"] if "length" in c else c["height"]),
                quat=_orientation(c, where, f"cylinders[{i}]"),
            )
        )
    start = _finite(raw["start"], where, "start")
    g = raw["goal"]
    volume = _cuboid(g["volume"], where, "goal.volume") if "volume" in g else None
    negatives = tuple(_cuboid(v, where, f"goal.negative_volumes[{i}]") for i, v in enumerate(g.get("negative_volumes", [])))
    if "pose" in g:
        position = _finite(g["pose"]["position"], where, "goal.pose.position")
        pose = make_pose(quat_to_matrix(_orientation(g["pose"], where, "goal.pose")), position)
        goal = UserGoal("pose", None, pose, volume, negatives)
        configs = np.zeros((0, 7))
    else:
        kind = "config" if "config" in g else "configs"
        configs = _finite(g[kind], where, f"goal.{kind}").reshape(-1, 7)
        goal = UserGoal(kind, configs[0].copy(), eef_pose(configs[:1])[0], volume, negatives)
    return UserProblem(
        name=raw["name"],
        start_config=start,
        goal=goal,
        obstacles=Obstacles.from_primitives(prims),
        goal_configs=configs,
        finger_width=float(raw.get("finger_width", finger_width)),
    )


def parse_problems(doc: Any) -> list[UserProblem]:
    """Validate a decoded problem file and build its problems (names must be unique)."""
    validate_document(doc)
    width = float(doc.get("finger_width", FINGER_WIDTH))
    problems = [_problem(i, raw, width) for i, raw in enumerate(doc["problems"])]
    seen: dict[str, int] = {}
    for i, p in enumerate(problems):
        if p.name in seen:
            raise ProblemFileError(f"problem {p.name!r} (problems[{i}]): name: already used by problems[{seen[p.name]}]")
        seen[p.name] = i
    return problems


def load_problems(path: str | Path) -> list[UserProblem]:
    """Read, validate and build the problems of a JSON problem file.

    Raises:
        FileNotFoundError: no such file.
        ProblemFileError: not JSON, or not a valid problem file (message names problem and field).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"problem file {str(path)!r} not found")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ProblemFileError(f"problem file {str(path)!r} is not valid JSON: {exc}") from None
    return parse_problems(doc)


# ---- export -------------------------------------------------------------------------------------
#: Export spellings: name -> (quaternion key, box size key, cylinder extent key).
CONVENTIONS = {
    "mpigen": ("quat", "dims", "height"),
    "wxyz_half_extents": ("quat_wxyz", "half_extents", "length"),
    "xyzw": ("quat_xyzw", "dims", "length"),
    "xyzw_half_extents": ("quat_xyzw", "half_extents", "height"),
}


def _quat_entry(quat, key: str) -> dict[str, list[float]]:
    w, x, y, z = np.asarray(quat, dtype=np.float64).tolist()
    return {key: [x, y, z, w] if key == "quat_xyzw" else [w, x, y, z]}


def _cuboid_dict(c: Cuboid, convention: str = "mpigen") -> dict[str, list[float]]:
    quat_key, size_key, _ = CONVENTIONS[convention]
    dims = np.asarray(c.dims, dtype=np.float64)
    size = (dims / 2 if size_key == "half_extents" else dims).tolist()
    return {"center": np.asarray(c.center).tolist(), size_key: size, **_quat_entry(c.quat, quat_key)}


def problem_to_dict(problem, name: str | None = None, goal_as: str = "config", *, convention: str = "mpigen",
                    finger_width: float | None = None) -> dict[str, Any]:
    """A problem file entry for a PlanningProblem (or UserProblem).

    Args:
        problem: start_config, goal (config, pose, volume, negative_volumes), obstacles, goal_configs.
        name: entry name (default: problem.name).
        goal_as: "config" (the goal configuration), "configs" (every goal configuration) or
            "pose" (the goal's right_gripper pose: the expert then solves IK).
        convention: key spellings, one of :data:`CONVENTIONS` (quaternion order, box size as full
            or half extents, cylinder height or length); all read back the same.
        finger_width: opening of each finger [m] written as the entry's ``finger_width`` (default:
            the problem's own `finger_width` if it has one, else none is written: 0.025 is read).
    """
    if goal_as not in GOAL_KINDS:
        raise ValueError(f"goal_as must be one of {', '.join(GOAL_KINDS)}, got {goal_as!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
    quat_key, _, length_key = CONVENTIONS[convention]
    obs = problem.obstacles
    prims = obs.primitives()
    entry: dict[str, Any] = {
        "name": name if name is not None else str(getattr(problem, "name", "") or "problem"),
        "cuboids": [_cuboid_dict(p, convention) for p in prims if isinstance(p, Cuboid)],
        "cylinders": [
            {"center": np.asarray(p.center).tolist(), "radius": float(p.radius), length_key: float(p.height),
             **_quat_entry(p.quat, quat_key)}
            for p in prims
            if isinstance(p, Cylinder)
        ],
        "start": np.asarray(problem.start_config, dtype=np.float64).tolist(),
    }
    goal = problem.goal
    if goal_as == "pose":
        pose = np.asarray(goal.pose, dtype=np.float64)
        g: dict[str, Any] = {"pose": {"position": pose[:3, 3].tolist(), **_quat_entry(matrix_to_quat(pose[:3, :3]), quat_key)}}
    elif goal_as == "configs":
        g = {"configs": np.asarray(problem.goal_configs, dtype=np.float64).reshape(-1, 7).tolist()}
    else:
        g = {"config": np.asarray(goal.config, dtype=np.float64).tolist()}
    if getattr(goal, "volume", None) is not None:
        g["volume"] = _cuboid_dict(goal.volume, convention)
    if getattr(goal, "negative_volumes", ()):
        g["negative_volumes"] = [_cuboid_dict(v, convention) for v in goal.negative_volumes]
    entry["goal"] = g
    width = finger_width if finger_width is not None else getattr(problem, "finger_width", None)
    if width is not None:
        entry["finger_width"] = float(width)
    return entry


def write_problems(path: str | Path, entries: list[dict[str, Any]]) -> None:
    """Write entries (from :func:`problem_to_dict`) as a problem file; validates them first."""
    doc = {"problems": list(entries)}
    validate_document(doc)
    Path(path).write_text(json.dumps(doc, indent=1))
