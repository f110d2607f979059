"""The dataset format (schema v1): array names, index columns, paths, manifest, writer, reader.

Depends only on numpy, zarr, pyarrow and fsspec. See schemas/SCHEMA.md.
"""

from schemas.arrays import ARRAYS, NUM_TIMESTEPS, SCENE_ARRAYS, TRAJECTORY_ARRAYS, ArraySpec
from schemas.exceptions import (ChecksumError, DatasetExistsError, DatasetNotFoundError, SchemaError,
                                SchemaVersionError)
from schemas.index import INDEX_COLUMNS, SCENE_TYPES, SPLITS, index_schema, rows_to_table
from schemas.manifest import ArrayEntry, Manifest, ShardEntry
from schemas.version import FORMAT_NAME, SCHEMA_VERSION

__all__ = [
    "ARRAYS", "ArrayEntry", "ArraySpec", "ChecksumError", "DatasetExistsError", "DatasetNotFoundError",
    "FORMAT_NAME", "INDEX_COLUMNS", "Manifest", "NUM_TIMESTEPS", "SCENE_ARRAYS", "SCENE_TYPES",
    "SCHEMA_VERSION", "SPLITS", "SchemaError", "SchemaVersionError", "ShardEntry", "TRAJECTORY_ARRAYS",
    "index_schema", "rows_to_table",
]
