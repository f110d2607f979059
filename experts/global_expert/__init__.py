"""The Global expert: IK + AIT* in joint space + collision-aware spline smoothing (imports OMPL lazily)."""

from experts.global_expert.config import GlobalExpertConfig

__all__ = ["GlobalExpertConfig"]
