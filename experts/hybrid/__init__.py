"""The Hybrid expert: OMPL AIT* for the floating gripper in SE(3), followed by a geometric fabric.

Import the parts from their modules (``experts.hybrid.expert.HybridExpert``,
``experts.hybrid.fabric.FabricController``, ``experts.hybrid.se3_planner.plan_se3``); this package
imports nothing at import time.
"""

__all__ = ["chain", "config", "expert", "fabric", "gripper", "leaves", "obstacles", "se3_planner"]
