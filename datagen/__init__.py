"""Distributed dataset generation on Ray: job config, plan, tasks, driver, stats, validate.

See docs/cluster.md for running on a cluster and schemas/SCHEMA.md for the output format.
"""

__all__ = ["assemble", "config", "driver", "exceptions", "plan", "protocol", "solver", "stats", "tasks", "validate"]
