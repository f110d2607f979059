"""experts/: the Global and Hybrid experts, verification, smoothing and trajectory metrics.

Nothing heavy is imported here (no OMPL): import the submodules you need.
"""

from experts.registry import expert_names, get_expert
from experts.result import ERROR_CODES, ExpertOutcome

__all__ = ["ERROR_CODES", "ExpertOutcome", "expert_names", "get_expert"]
