"""Headless PNG renders of the Panda with obstacles, ghost grippers and trajectories.

Uses pybullet's TinyRenderer (CPU, no display) in a private DIRECT client that is created and
disconnected inside each call (rendering is not on a hot path, and the collision client stays
untouched).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from robot.constants import FINGER_WIDTH, NEUTRAL_CONFIG, urdf_path
from robot.kinematics import EEF_INDEX, LINK_NAMES, as_batch, check_finger_width, fk
from robot.primitives import Obstacles
from robot.transforms import matrix_to_quat

__all__ = ["Camera", "CAMERA_PRESETS", "camera_for", "render", "render_image"]


@dataclass(frozen=True)
class Camera:
    """An orbit camera: looks at `target` [m] from `distance` [m], `yaw`/`pitch` [deg]."""

    target: tuple[float, float, float] = (0.4, 0.0, 0.3)
    distance: float = 1.8
    yaw: float = 55.0
    pitch: float = -28.0
    width: int = 800
    height: int = 600
    fov: float = 45.0

    def __post_init__(self):
        if self.width < 16 or self.height < 16:
            raise ValueError(f"camera width and height must be >= 16 pixels, got {self.width}x{self.height}")
        if not 0 < self.distance < 100:
            raise ValueError(f"camera distance must be in (0, 100) m, got {self.distance}")


CAMERA_PRESETS = ("default", "fixture", "front", "side", "top")


def camera_for(name: str, obstacles: Obstacles | None = None, width: int = 800, height: int = 600) -> Camera:
    """A named camera. "fixture" frames the robot and every obstacle (the scene's fixture);
    "default" the robot and the space in front of it; "front", "side", "top" are fixed views."""
    if name == "default":
        return Camera(width=width, height=height)
    if name == "front":
        return Camera(yaw=90.0, pitch=-15.0, width=width, height=height)
    if name == "side":
        return Camera(yaw=0.0, pitch=-15.0, width=width, height=height)
    if name == "top":
        return Camera(yaw=90.0, pitch=-89.0, distance=2.2, width=width, height=height)
    if name == "fixture":
        lo, hi = np.array([-0.1, -0.3, 0.0]), np.array([0.5, 0.3, 0.9])  # the robot itself
        if obstacles is not None and len(obstacles):
            mesh = obstacles.mesh()
            blo, bhi = mesh.bounds
            # very large slabs (floors, long tables) would zoom out too far: clip to 1.6 m around the robot
            lo = np.minimum(lo, np.clip(blo, -1.6, 1.6))
            hi = np.maximum(hi, np.clip(bhi, -1.6, 1.6))
        centre = (lo + hi) / 2
        extent = float(np.linalg.norm(hi - lo))
        return Camera(target=tuple(float(v) for v in centre), distance=max(1.2, 1.2 * extent), yaw=-140.0,
                      pitch=-38.0, width=width, height=height)
    raise ValueError(f"unknown camera {name!r}; valid cameras: {', '.join(CAMERA_PRESETS)}")


OBSTACLE_RGBA = (0.55, 0.6, 0.7, 1.0)
GHOST_RGBA = (0.2, 0.75, 0.3, 1.0)
PATH_RGBA = (0.95, 0.55, 0.1, 1.0)
FLOOR_RGBA = (0.93, 0.93, 0.9, 1.0)


def _xyzw(t: np.ndarray) -> list[float]:
    w, x, y, z = matrix_to_quat(t[:3, :3])
    return [float(x), float(y), float(z), float(w)]


def _add_obstacles(p, cid: int, obstacles: Obstacles) -> None:
    for c, d, q in zip(obstacles.cuboid_centers, obstacles.cuboid_dims, obstacles.cuboid_quats):
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=(d / 2).tolist(), rgbaColor=OBSTACLE_RGBA, physicsClientId=cid)
        p.createMultiBody(0, -1, vis, c.tolist(), [q[1], q[2], q[3], q[0]], physicsClientId=cid)
    for c, r, h, q in zip(obstacles.cylinder_centers, obstacles.cylinder_radii, obstacles.cylinder_heights, obstacles.cylinder_quats):
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=float(r), length=float(h), rgbaColor=OBSTACLE_RGBA, physicsClientId=cid)
        p.createMultiBody(0, -1, vis, c.tolist(), [q[1], q[2], q[3], q[0]], physicsClientId=cid)


def _add_ghost_gripper(p, cid: int, pose: np.ndarray, rgba, finger_width: float = FINGER_WIDTH) -> None:
    """Visual hand + fingers (open by `finger_width` [m] each) at T_right_gripper_in_base `pose` (4, 4)."""
    from robot import urdf

    frames = fk(NEUTRAL_CONFIG, finger_width)
    t_base_in_grip = np.linalg.inv(frames[EEF_INDEX])
    for m in urdf.meshes("visual"):
        if m.link not in ("panda_hand", "panda_leftfinger", "panda_rightfinger"):
            continue
        t = pose @ t_base_in_grip @ frames[LINK_NAMES.index(m.link)] @ m.origin
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(m.filename), rgbaColor=rgba, physicsClientId=cid)
        p.createMultiBody(0, -1, vis, t[:3, 3].tolist(), _xyzw(t), physicsClientId=cid)


def _add_points(p, cid: int, points: np.ndarray, radius: float, rgba) -> None:
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, physicsClientId=cid)
    for x in points:
        p.createMultiBody(0, -1, vis, [float(v) for v in x], physicsClientId=cid)


def _load_robot(p, cid: int, q: np.ndarray, finger_width: float = FINGER_WIDTH) -> int:
    robot = p.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=cid)
    arm = []
    for j in range(p.getNumJoints(robot, physicsClientId=cid)):
        info = p.getJointInfo(robot, j, physicsClientId=cid)
        if info[2] == p.JOINT_REVOLUTE:
            arm.append(j)
        elif info[2] == p.JOINT_PRISMATIC:
            p.resetJointState(robot, j, finger_width, physicsClientId=cid)
    for j, v in zip(arm, q):
        p.resetJointState(robot, j, float(v), physicsClientId=cid)
    return robot


def render_image(
    q: np.ndarray | None = None,
    obstacles: Obstacles | None = None,
    ghost_gripper_poses: Sequence[np.ndarray] | np.ndarray = (),
    trajectory: np.ndarray | None = None,
    camera: Camera | str | None = None,
    floor: bool = True,
    *,
    finger_width: float = FINGER_WIDTH,
) -> np.ndarray:
    """Render to an RGB image (H, W, 3) uint8. Arguments as in :func:`render`."""
    import pybullet as p

    finger_width = check_finger_width(finger_width)
    if camera is None:
        camera = "fixture" if obstacles is not None and len(obstacles) else "default"
    if isinstance(camera, str):
        camera = camera_for(camera, obstacles)
    if q is not None:
        q = as_batch(q, "q")[0][0]
    if trajectory is not None:
        trajectory = as_batch(trajectory, "trajectory")[0]
    poses = np.asarray(ghost_gripper_poses, dtype=np.float64).reshape(-1, 4, 4) if len(ghost_gripper_poses) else np.zeros((0, 4, 4))
    cid = p.connect(p.DIRECT)
    try:
        if floor:
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[1.5, 1.5, 0.002], rgbaColor=FLOOR_RGBA, physicsClientId=cid)
            p.createMultiBody(0, -1, vis, [0.3, 0, -0.003], physicsClientId=cid)
        if obstacles is not None and len(obstacles):
            _add_obstacles(p, cid, obstacles)
        if trajectory is not None:
            ee = fk(trajectory)[:, EEF_INDEX]
            _add_points(p, cid, ee[:, :3, 3], 0.008, PATH_RGBA)
            if q is None:
                q = trajectory[0]
            poses = np.concatenate([poses, ee[-1:]], axis=0)
        for pose in poses:
            _add_ghost_gripper(p, cid, pose, GHOST_RGBA, finger_width)
        if q is not None:
            _load_robot(p, cid, q, finger_width)
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(camera.target), distance=camera.distance, yaw=camera.yaw,
            pitch=camera.pitch, roll=0, upAxisIndex=2, physicsClientId=cid,
        )
        proj = p.computeProjectionMatrixFOV(camera.fov, camera.width / camera.height, 0.05, 20.0, physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(
            camera.width, camera.height, view, proj, renderer=p.ER_TINY_RENDERER,
            lightDirection=[0.6, 0.4, 1.0], shadow=1, physicsClientId=cid,
        )
    finally:
        p.disconnect(cid)
    img = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)
    return np.ascontiguousarray(img[..., :3])


def render(
    q: np.ndarray | None = None,
    obstacles: Obstacles | None = None,
    ghost_gripper_poses: Sequence[np.ndarray] | np.ndarray = (),
    trajectory: np.ndarray | None = None,
    out: str | Path = "robot.png",
    camera: Camera | str | None = None,
    floor: bool = True,
    *,
    finger_width: float = FINGER_WIDTH,
) -> Path:
    """Render a PNG of the robot, obstacles, ghost grippers and a trajectory; returns the path.

    Args:
        q: configuration (7,) [rad] of the robot drawn solid; None draws no robot (or the
            trajectory's first configuration when a trajectory is given).
        obstacles: scene obstacles (base frame), drawn grey-blue.
        ghost_gripper_poses: T_right_gripper_in_base poses (K, 4, 4) drawn as green grippers
            (targets); a trajectory adds a ghost at its last configuration.
        trajectory: configurations (T, 7); its end-effector path is drawn as orange dots.
        out: PNG path (parent folders are created).
        camera: a Camera or a preset name (:data:`CAMERA_PRESETS`); default "fixture" (frames
            the robot and all obstacles) when there are obstacles, else "default".
        floor: draw a floor plane at z = 0.
        finger_width: opening of each finger [m] of the robot and the ghost grippers.

    A str or Path given in the place of `trajectory` (the 4th positional argument) is taken as
    `out`, for callers that write ``render(q, obstacles, poses, path)``.
    """
    import os

    from PIL import Image

    if isinstance(trajectory, (str, os.PathLike)):
        trajectory, out = None, trajectory

    img = render_image(q, obstacles, ghost_gripper_poses, trajectory, camera, floor, finger_width=finger_width)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(out)
    return out
