"""The URDF's mesh files as arrays, loaded by trimesh once per machine and kept in a disk cache.

Importing trimesh (and the networkx / scipy modules it pulls in) costs ≈ 0.5 CPU-s, paid by every
process that builds a mesh collision checker: each solver child of a job, on its first scene. The
arrays trimesh produces are a pure function of the mesh file's bytes, the transform applied, what
is asked for and trimesh's version, so they are cached under that key as an `.npz` file; a later
process loads them in about a millisecond and gets the very same arrays (the same FCL BVHs, the same
datasets).

Where: `$MPIGEN_CACHE_DIR`, else `$XDG_CACHE_HOME/mpigen`, else `~/.cache/mpigen` (subfolder
`meshes/`). A file is written to a temporary name and renamed into place, so a reader never sees a
half-written one; a file that cannot be read is recomputed and replaced; a folder that cannot be
written leaves every load to trimesh (nothing fails).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = ["CACHE_FORMAT", "cache_dir", "collision_mesh", "visual_triangles"]

#: Bumped when what a cache file holds changes.
CACHE_FORMAT = 1


def cache_dir() -> Path:
    """The folder of the mesh cache (see the module docstring); not created here."""
    root = os.environ.get("MPIGEN_CACHE_DIR")
    if not root:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = os.path.join(xdg, "mpigen") if xdg else os.path.join(os.path.expanduser("~"), ".cache", "mpigen")
    return Path(root) / "meshes"


def _key(kind: str, filename: str, origin: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(f"{kind}|{CACHE_FORMAT}|trimesh {metadata.version('trimesh')}|".encode())
    h.update(Path(filename).read_bytes())
    h.update(np.ascontiguousarray(origin, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


def _cached(kind: str, filename: str, origin: np.ndarray, compute) -> dict[str, np.ndarray]:
    """The arrays `compute()` returns for (kind, file, origin), from the cache when it holds them."""
    path = cache_dir() / f"{kind}-{_key(kind, filename, origin)}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError):
        pass  # absent, unreadable or damaged: recompute (and replace it)
    arrays = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass  # a cache that cannot be written: every process computes
    return arrays


def collision_mesh(filename: str, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a collision mesh file with `origin` (4, 4)
    applied: trimesh's load (force="mesh"), merge_vertices, apply_transform."""

    def compute():
        import trimesh

        mesh = trimesh.load(filename, force="mesh")
        mesh.merge_vertices()
        mesh.apply_transform(origin)
        return {"vertices": np.asarray(mesh.vertices, dtype=np.float64), "faces": np.asarray(mesh.faces, dtype=np.int64)}

    a = _cached("collision", filename, origin, compute)
    return np.ascontiguousarray(a["vertices"]), np.ascontiguousarray(a["faces"])


def visual_triangles(filename: str, origin: np.ndarray) -> np.ndarray:
    """Triangles (F, 3, 3) float64 of a visual mesh file with `origin` (4, 4) applied (trimesh's
    load (force="mesh"), apply_transform)."""

    def compute():
        import trimesh

        mesh = trimesh.load(filename, force="mesh")
        mesh.apply_transform(origin)
        return {"triangles": np.asarray(mesh.triangles, dtype=np.float64)}

    return np.ascontiguousarray(_cached("visual", filename, origin, compute)["triangles"])
