"""Support volumes of a scene's goals, encoded the way a shard stores them.

A shard stores each scene's support volumes once (`volume_centers` / `volume_dims` /
`volume_quats`, V rows) and, per trajectory, the row of its goal's volume (`goal_volume`, -1 for
none) and a mask of its negative volumes (`negative_volumes`, V booleans); see schemas/SCHEMA.md.
`encode_goal_volumes` turns a scene's volume list and the goals' `Candidate.volume` /
`Candidate.negative_volumes` into that form. Pure numpy; no scene or planner imports.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _key(box) -> tuple:
    return tuple(np.round(np.concatenate([np.asarray(box.center, np.float64).ravel(),
                                          np.asarray(box.dims, np.float64).ravel(),
                                          np.asarray(box.quat, np.float64).ravel()]), 12).tolist())


def encode_goal_volumes(scene_volumes: Sequence, goals: Sequence) -> dict[str, np.ndarray]:
    """The volume table of one scene and each goal's volume row and negative mask.

    Args:
        scene_volumes: the scene's support volumes (Cuboid-likes: center, dims, quat), in order;
            they are the first rows of the table.
        goals: goal candidates (anything with `volume` (Cuboid-like or None) and
            `negative_volumes`). A volume that is not one of the scene's (by value) is appended
            to the table, so any goal can be encoded.

    Returns:
        {"volume_centers" (V, 3), "volume_dims" (V, 3), "volume_quats" (V, 4) float64,
         "goal_volume" (G,) int32 (-1: none), "negative_volumes" (G, V) bool}; V may be 0.

    Raises:
        ValueError: a goal lists its own volume among its negative volumes.
    """
    table: list = list(scene_volumes)
    rows: dict[tuple, int] = {}
    for i, v in enumerate(table):
        rows.setdefault(_key(v), i)

    def row_of(box) -> int:
        k = _key(box)
        if k not in rows:
            rows[k] = len(table)
            table.append(box)
        return rows[k]

    goal_rows, negative_rows = [], []
    for g in goals:
        vol = getattr(g, "volume", None)
        gi = -1 if vol is None else row_of(vol)
        negs = sorted({row_of(n) for n in (getattr(g, "negative_volumes", ()) or ())})
        if gi >= 0 and gi in negs:
            raise ValueError("a goal's support volume is also one of its negative volumes")
        goal_rows.append(gi)
        negative_rows.append(negs)
    v = len(table)
    mask = np.zeros((len(goal_rows), v), bool)
    for k, negs in enumerate(negative_rows):
        mask[k, negs] = True

    def stack(attr: str, width: int) -> np.ndarray:
        if not table:
            return np.zeros((0, width), np.float64)
        return np.array([np.asarray(getattr(b, attr), np.float64).ravel() for b in table], np.float64)

    return {"volume_centers": stack("center", 3), "volume_dims": stack("dims", 3),
            "volume_quats": stack("quat", 4), "goal_volume": np.array(goal_rows, np.int32),
            "negative_volumes": mask}


def pad_volume_table(centers: np.ndarray, dims: np.ndarray, quats: np.ndarray,
                     v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pad one scene's (k, ·) volume rows to `v` rows (zero size, quaternion (1, 0, 0, 0)), float32."""
    k = len(centers)
    c = np.zeros((v, 3), np.float32)
    d = np.zeros((v, 3), np.float32)
    q = np.zeros((v, 4), np.float32)
    q[:, 0] = 1.0
    c[:k], d[:k], q[:k] = centers, dims, quats
    return c, d, q


def pad_mask(mask: np.ndarray, v: int) -> np.ndarray:
    """Pad (…, k) negative-volume masks to (…, v) with False."""
    mask = np.asarray(mask, bool)
    out = np.zeros((*mask.shape[:-1], v), bool)
    out[..., : mask.shape[-1]] = mask
    return out
