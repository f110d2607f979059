"""Errors raised by schemas/ (all derive from core.errors.MpigenError)."""

from __future__ import annotations

from core.errors import MpigenError, UsageError


class SchemaError(MpigenError):
    """A dataset does not follow the format: a missing array, a wrong dtype, a bad manifest."""


class DatasetNotFoundError(UsageError, FileNotFoundError):
    """The path holds no dataset (no manifest.json), or something that is not an mpigen dataset."""


class DatasetExistsError(UsageError):
    """A writer was asked to start a new job where a dataset with committed shards already lives."""


class SchemaVersionError(SchemaError, UsageError):
    """The dataset was written with a schema version this code cannot read.

    The message says how to convert: read it with the release that wrote it, or regenerate it from
    the job config stored in its manifest.
    """

    def __init__(self, found: object, readable: tuple[int, ...], where: str):
        self.found = found
        self.readable = readable
        super().__init__(
            f"{where}: dataset schema_version {found!r} is not readable by this mpigen "
            f"(reads {', '.join(map(str, readable))}); read it with the mpigen release that wrote it, "
            f"or regenerate it from the job config in its manifest: `mpigen generate --config JOB.yaml "
            f"--out NEW_PATH` (see schemas/SCHEMA.md, 'Versions and conversion')"
        )


class ChecksumError(SchemaError):
    """A stored file's bytes differ from the digest the manifest recorded when it was committed."""
