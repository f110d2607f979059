"""PNG of a scene: the robot at a problem's start, a ghost gripper at its target, the volumes.

:func:`render_scene` builds the problems of (scene type, seed) with :func:`scenes.generate.build_problems`
(a one-scene mix of that type) and draws its first pair. The drawing is matplotlib (Agg, headless):
obstacles as shaded faces, the support volume of the target as a green wireframe, negative volumes
red, the arm as its link chain with the gripper outline, the ghost gripper at the target in orange.
Two views: from behind and beside the robot (facing the fixture) and from above.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robot.constants import FINGER_WIDTH
from robot.kinematics import EEF_INDEX, LINK_NAMES, fk
from scenes.config import ProblemMix, SceneConfig, check_scene_type
from scenes.primitives import Cuboid, Obstacles

__all__ = ["render_scene", "draw_problem"]

_ARM_LINKS = ("panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4",
              "panda_link5", "panda_link6", "panda_link7", "panda_link8")


def _gripper_outline(pose: np.ndarray, finger_width: float = FINGER_WIDTH) -> list[np.ndarray]:
    """Line strips (k, 3) of a gripper drawn at T_right_gripper_in_base: palm bar, two fingers
    (each `finger_width` [m] off the hand's centre plane, plus 1 cm for the finger pad) and the
    stem back to the flange (right_gripper's z axis is the approach direction)."""
    w = finger_width + 0.01
    local = [
        np.array([[0, -w, -0.045], [0, w, -0.045]]),  # palm
        np.array([[0, -w, -0.045], [0, -w, 0.0]]),  # finger
        np.array([[0, w, -0.045], [0, w, 0.0]]),  # finger
        np.array([[0, 0, -0.045], [0, 0, -0.1]]),  # stem to the flange
    ]
    # the fingers open along the hand's y axis; right_gripper is the hand turned by π about z, so
    # its y axis is the opening direction too (up to sign, irrelevant for drawing)
    r, t = pose[:3, :3], pose[:3, 3]
    return [seg @ r.T + t for seg in local]


def _box_faces(box: Cuboid) -> list[np.ndarray]:
    h = box.dims / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    corners = corners @ box.rotation.T + box.center
    idx = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return [corners[list(f)] for f in idx]


def _box_edges(box: Cuboid) -> list[np.ndarray]:
    h = box.dims / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    corners = corners @ box.rotation.T + box.center
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if bin(i ^ j).count("1") == 1:
                edges.append(corners[[i, j]])
    return edges


def _draw(ax, obstacles: Obstacles, q: np.ndarray | None, ghosts, volume, negatives, elev, azim,
          finger_width: float = FINGER_WIDTH) -> None:
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    faces = []
    colours = []
    for prim in obstacles.primitives():
        if isinstance(prim, Cuboid):
            faces += _box_faces(prim)
            colours += [(0.55, 0.6, 0.7, 0.35)] * 6
        else:
            mesh = prim.mesh(sections=24)
            faces += list(mesh.vertices[mesh.faces])
            colours += [(0.45, 0.55, 0.75, 0.35)] * len(mesh.faces)
    ax.add_collection3d(Poly3DCollection(faces, facecolors=colours, edgecolors=(0.2, 0.2, 0.3, 0.25), linewidths=0.3))
    if volume is not None:
        ax.add_collection3d(Line3DCollection(_box_edges(volume), colors="green", linewidths=1.2))
    for neg in negatives:
        ax.add_collection3d(Line3DCollection(_box_edges(neg), colors="red", linewidths=0.6, linestyles="dashed"))
    if q is not None:
        frames = fk(np.asarray(q)[None], finger_width)[0]
        pts = np.array([frames[LINK_NAMES.index(n)][:3, 3] for n in _ARM_LINKS])
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-o", color="black", lw=3, ms=3)
        ax.add_collection3d(Line3DCollection(_gripper_outline(frames[EEF_INDEX], finger_width), colors="black", linewidths=2))
    for pose in ghosts:
        ax.add_collection3d(Line3DCollection(_gripper_outline(pose, finger_width), colors="darkorange", linewidths=2.5))
        ax.scatter(*pose[:3, 3], color="darkorange", s=12)
    lo = np.array([-0.4, -0.9, -0.05])
    hi = np.array([1.2, 0.9, 1.0])
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def draw_problem(problem, out: str | Path, title: str = "") -> Path:
    """Render one PlanningProblem (robot at its start, ghost gripper at its goal, fingers at the
    problem's ``finger_width``) to a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(13, 6))
    goal = problem.goal
    for k, (elev, azim) in enumerate(((22, -150), (70, -175))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        _draw(ax, problem.obstacles, problem.start_config, [goal.pose], goal.volume, goal.negative_volumes, elev, azim,
              problem.finger_width)
    fig.suptitle(title or problem.name)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def render_scene(scene_type: str, seed: int, out: str | Path, config: SceneConfig | None = None,
                 problem_type: str = "task", direction: str = "forward", candidate_config=None,
                 renderer: str = "auto", finger_width: float = FINGER_WIDTH) -> Path:
    """Render scene `seed` of `scene_type` (job seed `seed`, scene index 0) with the robot at the
    first pair's start and a ghost gripper at its target; returns the PNG path.

    Args:
        renderer: "pybullet" (robot.render: the Panda's meshes, TinyRenderer, "fixture" camera),
            "matplotlib" (this module: two views, support volume green, negative volumes red), or
            "auto" (pybullet when robot.render is importable).
        finger_width: opening of each finger [m] (0 to 0.04): the candidates are drawn (collision
            checked) at it, and the robot and the ghost gripper drawn with it.
    """
    from scenes.generate import build_problems

    check_scene_type(scene_type)
    if renderer not in ("auto", "pybullet", "matplotlib"):
        raise ValueError(f"renderer must be one of auto, pybullet, matplotlib, got {renderer!r}")
    mix = ProblemMix.only(scene_type, problem_type)
    configs = {scene_type: config} if config is not None else None
    scene, ptype, pairs = build_problems(int(seed), 0, mix, configs, candidates_per_set=2, max_pairs=1,
                                         candidate_config=candidate_config, finger_width=finger_width)
    problem = pairs[0].problem(direction)
    if renderer in ("auto", "pybullet"):
        try:
            from robot.render import render as robot_render
        except ImportError:
            if renderer == "pybullet":
                raise
            robot_render = None
        if robot_render is not None:
            return Path(robot_render(q=problem.start_config, obstacles=problem.obstacles,
                                     ghost_gripper_poses=[problem.goal.pose], out=out, camera="fixture",
                                     finger_width=problem.finger_width))
    title = f"{scene_type} / {ptype} · seed {seed} · {problem.name}"
    return draw_problem(problem, out, title)
