"""Rendering: PNGs of the robot (pybullet TinyRenderer) and the `mpigen render` command."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from mpigen.cli import main
from robot.constants import NEUTRAL_CONFIG
from robot.kinematics import EEF_INDEX, fk
from robot.primitives import Cuboid, Obstacles
from robot.render import Camera, camera_for, render, render_image

SMALL = Camera(width=160, height=120)


def test_robot_is_drawn_where_fk_puts_it():
    empty = render_image(None, camera=SMALL, floor=False)
    robot = render_image(NEUTRAL_CONFIG, camera=SMALL, floor=False)
    assert empty.shape == (120, 160, 3) and empty.dtype == np.uint8
    changed = np.any(robot != empty, axis=-1)
    assert 0.02 < changed.mean() < 0.5  # a robot-sized blob, not nothing and not everything
    folded = NEUTRAL_CONFIG.copy()
    folded[0] += 1.5
    assert np.any(render_image(folded, camera=SMALL, floor=False) != robot)


def test_obstacles_ghosts_and_trajectory(tmp_path):
    obs = Obstacles.from_primitives([Cuboid([0.6, 0.0, 0.2], [0.2, 0.6, 0.4])])
    q2 = NEUTRAL_CONFIG + np.array([0.6, 0.2, 0, 0.3, 0, 0, 0])
    traj = np.linspace(NEUTRAL_CONFIG, q2, 10)
    out = render(obstacles=obs, trajectory=traj, ghost_gripper_poses=[fk(q2)[EEF_INDEX]],
                 out=tmp_path / "sub" / "scene.png", camera=Camera(width=200, height=150))
    img = np.asarray(Image.open(out))
    assert img.shape == (150, 200, 3)
    green = (img[..., 1] > 150) & (img[..., 0] < 120) & (img[..., 2] < 120)
    assert green.sum() > 5  # the ghost gripper
    # positional out (as scenes.render calls it) and a preset camera
    path = render(NEUTRAL_CONFIG, obs, [fk(q2)[EEF_INDEX]], str(tmp_path / "p.png"), camera="fixture")
    assert path.exists()


def test_bad_camera_and_config():
    with pytest.raises(ValueError, match="valid cameras"):
        camera_for("sideways")
    with pytest.raises(ValueError, match="shape"):
        render_image(np.zeros(5), camera=SMALL)
    with pytest.raises(ValueError, match="pixels"):
        Camera(width=2)


def test_cli_render_robot(tmp_path, capsys):
    out = tmp_path / "robot.png"
    assert main(["render", "robot", "--config", "neutral", "--out", str(out)]) == 0
    assert Image.open(out).size == (800, 600)
    assert main(["render", "robot", "--config", "0,0,0,-1,0,1,0", "--out", str(tmp_path / "b.png")]) == 0
    assert main(["render", "robot", "--config", "1,2,3", "--out", str(tmp_path / "c.png")]) == 2
    assert "7 comma-separated" in capsys.readouterr().err
    assert main(["render", "robot", "--config", "0,0,0,0,0,0,0", "--out", str(tmp_path / "d.png")]) == 2
    assert "outside its limits" in capsys.readouterr().err
    assert not (tmp_path / "c.png").exists() and not (tmp_path / "d.png").exists()


def test_finger_width_is_drawn(tmp_path, capsys):
    """A close view of the hand: the fingers' opening shows, for the robot and the ghost gripper."""
    hand = fk(NEUTRAL_CONFIG)[EEF_INDEX, :3, 3]
    close = Camera(target=tuple(hand), distance=0.3, yaw=90.0, pitch=-10.0, width=160, height=120)
    paper = render_image(NEUTRAL_CONFIG, camera=close, floor=False)
    assert np.array_equal(paper, render_image(NEUTRAL_CONFIG, camera=close, floor=False, finger_width=0.025))
    shut = render_image(NEUTRAL_CONFIG, camera=close, floor=False, finger_width=0.0)
    wide = render_image(NEUTRAL_CONFIG, camera=close, floor=False, finger_width=0.04)
    assert np.any(shut != paper, axis=-1).mean() > 0.002 and np.any(wide != paper, axis=-1).mean() > 0.002
    ghost = lambda w: render_image(ghost_gripper_poses=[fk(NEUTRAL_CONFIG)[EEF_INDEX]], camera=close, floor=False,  # noqa: E731
                                   finger_width=w)
    assert np.any(ghost(0.04) != ghost(0.0))
    out = tmp_path / "open.png"
    assert main(["render", "robot", "--finger-width", "0.04", "--out", str(out)]) == 0 and out.exists()
    assert main(["render", "robot", "--finger-width", "0.05", "--out", str(tmp_path / "x.png")]) == 2
    assert "--finger-width must be in [0.0, 0.04]" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
