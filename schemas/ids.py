"""Stable identifiers of the dataset contract.

`scene_id` and `problem_id` are pure functions of integers and names, hashed with BLAKE2b and
truncated to 63 bits (so they fit int64 and are never negative). The same (job seed, scene index,
pair index, direction, expert) always gives the same `problem_id`, on every machine and Python.
"""

from __future__ import annotations

import hashlib

DIRECTIONS = ("forward", "backward")
EXPERTS = ("global", "hybrid")


def _h63(*parts: object) -> int:
    text = "\x1f".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little") & (2**63 - 1)


def scene_id(job_seed: int, scene_index: int) -> int:
    """Identifier of the scene `scene_index` of the job seeded with `job_seed`."""
    return _h63("mpigen-scene-v1", int(job_seed), int(scene_index))


def problem_id(job_seed: int, scene_index: int, pair_index: int, direction: str, expert: str) -> int:
    """Identifier of one attempted problem: one row of the index."""
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
    if expert not in EXPERTS:
        raise ValueError(f"expert must be one of {EXPERTS}, got {expert!r}")
    return _h63("mpigen-problem-v1", int(job_seed), int(scene_index), int(pair_index), direction, expert)
