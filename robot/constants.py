"""Franka Panda constants, in one place.

Joint axes and origins are *not* here: they are read from the URDF that ships in pybullet_data
(see :mod:`robot.urdf`). Units: radians, rad/s, rad/s², metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

DOF = 7

#: Published joint limits [rad], shape (7, 2) as (lower, upper).
JOINT_LIMITS = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)
JOINT_LIMITS.flags.writeable = False

#: "Real" limits used by planners, IK, normalisation and verification: joint 6 is (0.05, 3.75).
REAL_JOINT_LIMITS = JOINT_LIMITS.copy()
REAL_JOINT_LIMITS[5] = (0.05, 3.75)
REAL_JOINT_LIMITS.flags.writeable = False

#: Velocity limits [rad/s], shape (7,).
VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
VELOCITY_LIMITS.flags.writeable = False

#: Acceleration limits [rad/s²], shape (7,).
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
ACCELERATION_LIMITS.flags.writeable = False

#: The neutral configuration [rad], shape (7,).
NEUTRAL_CONFIG = np.array([-0.01779, -0.76012, 0.01978, -2.34205, 0.02984, 1.54119, 0.75345])
NEUTRAL_CONFIG.flags.writeable = False

#: Opening of each finger [m] (prismatic joint position), as in the reference.
FINGER_WIDTH = 0.025

#: right_gripper = panda_link8 · translate(z = RIGHT_GRIPPER_OFFSET_Z) · Rz(RIGHT_GRIPPER_YAW).
RIGHT_GRIPPER_OFFSET_Z = 0.1
RIGHT_GRIPPER_YAW = 3.0 * np.pi / 4.0

#: Tolerance used when checking that a configuration is within limits [rad].
LIMIT_TOLERANCE = 1e-5


def urdf_path() -> Path:
    """Path of `franka_panda/panda.urdf` inside the installed pybullet_data package."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not path.exists():  # pragma: no cover - broken install
        raise FileNotFoundError(f"pybullet_data has no franka_panda/panda.urdf at {path}")
    return path


def data_path(name: str) -> Path:
    """Path of a data file shipped in robot/data (sphere model, cached surface points)."""
    return Path(__file__).resolve().parent / "data" / name
