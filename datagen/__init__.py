"""Distributed dataset generation on Ray: job config, sharding, tasks, driver, stats, validate.

See docs/cluster.md for running on a cluster and schemas/SCHEMA.md for the output format.
"""

__all__ = ["assemble", "config", "driver", "exceptions", "protocol", "sharding", "solver", "stats", "tasks", "validate"]
