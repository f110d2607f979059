"""The package layers of docs/architecture.md, checked on the source: each package imports only
the packages below it (a static scan of every import statement, lazy ones inside functions too)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package -> the packages it may import (docs/architecture.md, "Layers").
ALLOWED: dict[str, frozenset[str]] = {
    "core": frozenset(),
    "robot": frozenset({"core"}),
    "schemas": frozenset({"core"}),
    "scenes": frozenset({"core", "robot", "schemas"}),
    "experts": frozenset({"core", "robot", "schemas", "scenes"}),
    "datagen": frozenset({"core", "robot", "schemas", "scenes", "experts"}),
    "training": frozenset({"core", "robot", "schemas", "scenes", "experts"}),
    "mpigen": frozenset({"core", "robot", "schemas", "scenes", "experts", "datagen", "training"}),
}


def imported_packages(path: Path) -> set[str]:
    """Top-level mpigen packages imported anywhere in one file (absolute imports only)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names & set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"package {package} has no source files"
    bad = {f"{f.relative_to(ROOT)} imports {name}"
           for f in files for name in imported_packages(f) - ALLOWED[package] - {package}}
    assert not bad, "layering violations:\n" + "\n".join(sorted(bad))


def test_scan_sees_a_violation(tmp_path):
    """The scan itself can fail: a lazy upward import inside a function is found."""
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from datagen.driver import run\n    import training.stream\n")
    assert imported_packages(f) == {"datagen", "training"}
