"""Path templates of a dataset (relative to its root directory or URL).

    DATASET/
      manifest.json              MANIFEST_PATH
      index.parquet              INDEX_PATH (rebuilt from the per-shard files)
      shards/<id>.zarr/          SHARD_GROUP_TEMPLATE: one Zarr v3 group per shard
      shards/<id>.parquet        SHARD_INDEX_TEMPLATE: that shard's index rows

A shard id is `<split>-<number:06d>` (SHARD_ID_TEMPLATE), e.g. `train-000012`: shards hold the
scenes of one split only. Names starting with TEMP_PREFIX are uncommitted work that a writer
deletes when it opens the dataset.
"""

from __future__ import annotations

import re

MANIFEST_PATH = "manifest.json"
INDEX_PATH = "index.parquet"
SHARDS_DIR = "shards"
SHARD_GROUP_TEMPLATE = SHARDS_DIR + "/{shard_id}.zarr"
SHARD_INDEX_TEMPLATE = SHARDS_DIR + "/{shard_id}.parquet"
SHARD_ID_TEMPLATE = "{split}-{number:06d}"
SHARD_ID_PATTERN = re.compile(r"^(train|val|test)-(\d{6,})$")
TEMP_PREFIX = ".tmp-"


def shard_id(split: str, number: int) -> str:
    """The id of shard `number` (0-based) of `split`."""
    if number < 0:
        raise ValueError(f"shard number must be >= 0, got {number!r}")
    return SHARD_ID_TEMPLATE.format(split=split, number=int(number))


def shard_group_path(shard_id_: str) -> str:
    """Relative path of a shard's Zarr group."""
    return SHARD_GROUP_TEMPLATE.format(shard_id=shard_id_)


def shard_index_path(shard_id_: str) -> str:
    """Relative path of a shard's Parquet index rows."""
    return SHARD_INDEX_TEMPLATE.format(shard_id=shard_id_)
