"""Rows of a per-configuration query remembered by configuration: `RowMemo`.

A checker's distance rows depend only on the configuration (and the query's own arguments, the
`tag`), for as long as its obstacles stay; the motion certificates of one scene ask for the same
configurations again and again (a path's ends, the rescue re-certifying what smoothing certified).
"""

from __future__ import annotations

import numpy as np

__all__ = ["RowMemo"]


class RowMemo:
    """Rows keyed by (tag, configuration bytes); emptied once it holds more than `limit` rows.

    The owner clears it whenever what the rows depend on changes (a checker's obstacles).
    """

    def __init__(self, limit: int):
        self.limit = int(limit)
        self._rows: dict[tuple, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def clear(self) -> None:
        self._rows.clear()

    def fill(self, qb: np.ndarray, out: np.ndarray, tag) -> list[tuple[int, tuple]]:
        """Copy the known rows of the configurations `qb` (B, 7) into `out` (B, K); return (index,
        key) of the others, for `put` once computed."""
        if len(self._rows) > self.limit:
            self._rows.clear()
        todo = []
        for i, qi in enumerate(qb):
            key = (tag, qi.tobytes())
            row = self._rows.get(key)
            if row is None:
                todo.append((i, key))
            else:
                out[i] = row
        return todo

    def get(self, key: tuple) -> np.ndarray | None:
        """The row remembered under `key` ((tag, configuration bytes)), or None (not a copy: read only)."""
        return self._rows.get(key)

    def put(self, key: tuple, row: np.ndarray) -> None:
        """Remember `row` (copied) under a key `fill` returned."""
        self._rows[key] = np.array(row, copy=True)
