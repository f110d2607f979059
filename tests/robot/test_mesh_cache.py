"""robot.mesh_cache: trimesh's arrays, exactly, from a disk cache that no reader sees half-written."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from robot import urdf
from robot.mesh_cache import cache_dir, collision_mesh, visual_triangles


def _trimesh_collision(m):
    import trimesh

    mesh = trimesh.load(m.filename, force="mesh")
    mesh.merge_vertices()
    mesh.apply_transform(m.origin)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MPIGEN_CACHE_DIR", str(tmp_path / "c"))
    return tmp_path / "c" / "meshes"


def test_cached_arrays_equal_trimesh_exactly_cold_and_warm(cache):
    meshes = urdf.meshes("collision")
    assert cache_dir() == cache and not cache.exists()
    cold = [collision_mesh(m.filename, m.origin) for m in meshes]
    # the right finger shares the left one's file under another origin: its own entry
    assert len(list(cache.glob("collision-*.npz"))) == len(meshes)
    warm = [collision_mesh(m.filename, m.origin) for m in meshes]
    for m, (v0, f0), (v1, f1) in zip(meshes, cold, warm):
        tv, tf = _trimesh_collision(m)
        assert v1.dtype == np.float64 and f1.dtype == np.int64
        assert np.array_equal(v0, tv) and np.array_equal(f0, tf) and np.array_equal(v1, tv) and np.array_equal(f1, tf)
    vis = urdf.meshes("visual")[0]
    import trimesh

    ref = trimesh.load(vis.filename, force="mesh")
    ref.apply_transform(vis.origin)
    assert np.array_equal(visual_triangles(vis.filename, vis.origin), np.asarray(ref.triangles))
    assert not list(cache.glob("*.tmp"))


def test_a_warm_process_loads_the_meshes_without_importing_trimesh(cache):
    code = ("import sys; from robot.collision.fcl_checker import link_meshes; n = len(link_meshes()); "
            "print(n, 'trimesh' in sys.modules)")
    env = dict(os.environ, MPIGEN_CACHE_DIR=str(cache.parent))
    first = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    second = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    n = len(urdf.meshes("collision"))
    assert first.stdout.split() == [str(n), "True"]  # cold: trimesh loaded the files
    assert second.stdout.split() == [str(n), "False"]  # warm: the cache alone


def test_a_damaged_entry_is_recomputed_and_replaced(cache):
    m = urdf.meshes("collision")[0]
    v, f = collision_mesh(m.filename, m.origin)
    (entry,) = cache.glob("collision-*.npz")
    entry.write_bytes(b"not an npz")
    v2, f2 = collision_mesh(m.filename, m.origin)
    assert np.array_equal(v, v2) and np.array_equal(f, f2)
    with np.load(entry) as z:  # written again, whole
        assert np.array_equal(z["vertices"], v)


def test_a_cache_that_cannot_be_written_still_gives_the_arrays(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("MPIGEN_CACHE_DIR", str(blocker))
    m = urdf.meshes("collision")[0]
    v, f = collision_mesh(m.filename, m.origin)
    tv, tf = _trimesh_collision(m)
    assert np.array_equal(v, tv) and np.array_equal(f, tf)


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("MPIGEN_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "mpigen" / "meshes"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_dir() == __import__("pathlib").Path(os.path.expanduser("~")) / ".cache" / "mpigen" / "meshes"
