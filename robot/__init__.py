"""The Franka Panda: constants, kinematics, IK, collision checkers, surface points."""
