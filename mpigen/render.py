"""`mpigen render`: PNG renders of the robot at a configuration, or of a generated scene.

    mpigen render robot --config neutral --out robot.png
    mpigen render robot --config 0,-0.5,0,-2.3,0,1.8,0.8 --camera front --out robot.png
    mpigen render robot --config neutral --finger-width 0.04 --out open.png
    mpigen render scene --type tabletop --seed 3 --out scene.png
    mpigen render scene --type cubby --seed 3 --finger-width 0.04 --out open.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mpigen.errors import UsageError
from scenes.registry import SCENE_TYPE_NAMES as SCENE_TYPES  # names only: imports no generator

__all__ = ["add_arguments", "run", "parse_config", "parse_finger_width"]


def parse_config(text: str):
    """'neutral' or seven comma-separated joint angles [rad] -> (7,) array; UsageError otherwise."""
    import numpy as np

    from robot.constants import JOINT_LIMITS, LIMIT_TOLERANCE, NEUTRAL_CONFIG

    if text.strip().lower() == "neutral":
        return NEUTRAL_CONFIG.copy()
    try:
        q = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"--config must be 'neutral' or 7 comma-separated angles in radians, got {text!r}") from None
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise UsageError(f"--config must be 'neutral' or 7 comma-separated finite angles in radians, got {text!r}")
    low = q < JOINT_LIMITS[:, 0] - LIMIT_TOLERANCE
    high = q > JOINT_LIMITS[:, 1] + LIMIT_TOLERANCE
    if low.any() or high.any():
        j = int((low | high).argmax())
        raise UsageError(
            f"--config joint {j + 1} = {q[j]} rad is outside its limits [{JOINT_LIMITS[j, 0]}, {JOINT_LIMITS[j, 1]}]"
        )
    return q


def parse_finger_width(value):
    """--finger-width [m per finger] (None: the default 0.025); UsageError outside 0 to 0.04."""
    from robot.constants import FINGER_WIDTH
    from robot.kinematics import check_finger_width

    if value is None:
        return FINGER_WIDTH
    try:
        return check_finger_width(value, "--finger-width")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from robot.render import CAMERA_PRESETS

    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    robot = sub.add_parser("robot", help="the Panda at a configuration", description="the Panda at a configuration")
    robot.add_argument("--config", default="neutral", help="'neutral' (default) or q1,...,q7 in radians")
    robot.add_argument("--camera", default="default", choices=CAMERA_PRESETS, help="view (default: default)")
    robot.add_argument("--out", default="robot.png", help="PNG path (default robot.png)")
    robot.add_argument("--finger-width", type=float, default=None, metavar="M",
                       help="opening of each finger [m], 0 to 0.04 (default 0.025)")
    scene = sub.add_parser("scene", help="a generated scene with its start and target",
                           description="a generated scene with its start and target")
    scene.add_argument("--type", required=True, choices=SCENE_TYPES, help="scene type")
    scene.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    scene.add_argument("--out", default="scene.png", help="PNG path (default scene.png)")
    scene.add_argument("--finger-width", type=float, default=None, metavar="M",
                       help="opening of each finger [m], 0 to 0.04, for the candidates and the drawing (default 0.025)")


def run(args: argparse.Namespace) -> int:
    if args.what == "robot":
        from robot.render import render

        q = parse_config(args.config)
        out = render(q, out=args.out, camera=args.camera, finger_width=parse_finger_width(args.finger_width))
    else:
        try:
            from scenes.render import render_scene
        except ImportError as exc:
            raise UsageError(f"'mpigen render scene' needs scenes.render.render_scene, which is not available: {exc}") from None
        if args.seed < 0:
            raise UsageError(f"--seed must be >= 0, got {args.seed}")
        out = render_scene(args.type, args.seed, args.out, finger_width=parse_finger_width(args.finger_width))
    print(f"wrote {Path(out)}")
    return 0
