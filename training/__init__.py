"""Streaming loader with fresh point clouds, the MπNets policy, its trainer and rollout evaluation."""

from training.losses import LossWeights, RobotPoints, policy_losses
from training.model import POLICY_CONFIGS, MotionPolicyNetwork, PolicyConfig, policy_config
from training.pointcloud import FaceTable, PointCloudSampler
from training.rollout import RolloutConfig, evaluate_split, evaluate_trajectory, rollout, summarize
from training.stream import TrajectoryStream
from training.trainer import TrainConfig, Trainer, train

__all__ = [
    "FaceTable",
    "LossWeights",
    "MotionPolicyNetwork",
    "POLICY_CONFIGS",
    "PointCloudSampler",
    "PolicyConfig",
    "RobotPoints",
    "RolloutConfig",
    "TrainConfig",
    "Trainer",
    "TrajectoryStream",
    "evaluate_split",
    "evaluate_trajectory",
    "policy_config",
    "policy_losses",
    "rollout",
    "summarize",
    "train",
]
