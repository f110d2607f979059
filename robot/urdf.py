"""Read the Panda's kinematic chain from the URDF in pybullet_data (no hand-typed numbers)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from robot.constants import urdf_path
from robot.transforms import make_pose, rpy_to_matrix


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint: `T_child_in_parent = origin · motion(q · axis)`."""

    name: str
    type: str  # revolute | prismatic | fixed
    parent: str
    child: str
    origin: np.ndarray  # (4, 4)
    axis: np.ndarray  # (3,)


@dataclass(frozen=True)
class UrdfMesh:
    link: str
    filename: Path  # absolute path of the mesh file
    origin: np.ndarray  # (4, 4) mesh frame in the link frame
    kind: str  # visual | collision


def _origin(elem: ET.Element | None) -> np.ndarray:
    if elem is None:
        return np.eye(4)
    xyz = np.array([float(v) for v in elem.get("xyz", "0 0 0").split()])
    rpy = np.array([float(v) for v in elem.get("rpy", "0 0 0").split()])
    return make_pose(rpy_to_matrix(rpy), xyz)


@lru_cache(maxsize=4)
def _parse(path: str) -> tuple[tuple[UrdfJoint, ...], tuple[UrdfMesh, ...]]:
    root = ET.parse(path).getroot()
    joints = []
    for j in root.findall("joint"):
        axis = j.find("axis")
        joints.append(
            UrdfJoint(
                name=j.get("name"),
                type=j.get("type"),
                parent=j.find("parent").get("link"),
                child=j.find("child").get("link"),
                origin=_origin(j.find("origin")),
                axis=np.array([float(v) for v in axis.get("xyz").split()]) if axis is not None else np.zeros(3),
            )
        )
    meshes = []
    base = Path(path).parent
    for link in root.findall("link"):
        for kind in ("visual", "collision"):
            for el in link.findall(kind):
                mesh = el.find("geometry/mesh")
                if mesh is None:
                    continue
                fname = mesh.get("filename").replace("package://", "")
                meshes.append(UrdfMesh(link.get("name"), base / fname, _origin(el.find("origin")), kind))
    return tuple(joints), tuple(meshes)


def joints(path: Path | None = None) -> tuple[UrdfJoint, ...]:
    """All joints of the URDF, in file order."""
    return _parse(str(path or urdf_path()))[0]


def meshes(kind: str, path: Path | None = None) -> tuple[UrdfMesh, ...]:
    """Mesh files of every link, `kind` in {"visual", "collision"}."""
    if kind not in ("visual", "collision"):
        raise ValueError(f"mesh kind must be 'visual' or 'collision', got {kind!r}")
    return tuple(m for m in _parse(str(path or urdf_path()))[1] if m.kind == kind)
