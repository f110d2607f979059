"""The dataset format (schema v1): array names, index columns, paths, manifest, writer, reader.

Depends only on numpy, zarr, pyarrow and fsspec. See schemas/SCHEMA.md.

The names below are imported on first use (PEP 562): `import schemas.ids` or `schemas.storage`
(the driver's lease, before the job starts) loads that module and what it needs, not pyarrow and
the manifest with it.
"""

from __future__ import annotations

import importlib

#: public name -> the schemas module that defines it
_EXPORTS = {
    **dict.fromkeys(("ARRAYS", "NUM_TIMESTEPS", "SCENE_ARRAYS", "TRAJECTORY_ARRAYS", "ArraySpec"), "schemas.arrays"),
    **dict.fromkeys(("ChecksumError", "DatasetExistsError", "DatasetNotFoundError", "SchemaError",
                     "SchemaVersionError"), "schemas.exceptions"),
    **dict.fromkeys(("INDEX_COLUMNS", "SCENE_TYPES", "SPLITS", "index_schema", "rows_to_table"), "schemas.index"),
    **dict.fromkeys(("ArrayEntry", "Manifest", "ShardEntry"), "schemas.manifest"),
    **dict.fromkeys(("FORMAT_NAME", "SCHEMA_VERSION"), "schemas.version"),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'schemas' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
