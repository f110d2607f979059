"""The dataset format's name and version (bump SCHEMA_VERSION when an array or column is removed
or changes meaning; adding arrays or columns keeps the version)."""

from __future__ import annotations

#: Name written into every manifest, so a foreign JSON file is recognised as foreign.
FORMAT_NAME = "mpigen-dataset"

#: Version of the layout described in schemas/SCHEMA.md.
SCHEMA_VERSION = 1

#: Versions this code reads. A manifest with another version raises SchemaVersionError.
READABLE_VERSIONS = (1,)

#: Checksum algorithm of the manifest's file digests (hashlib.blake2b, 16-byte digest, hex).
CHECKSUM_ALGORITHM = "blake2b-128"
