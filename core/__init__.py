"""core: the lowest layer of mpigen: the root of every error the packages raise on purpose.

Every package (robot/, schemas/, scenes/, experts/, datagen/, training/) may import it; it imports
nothing of theirs. The command-line shell (mpigen/) maps :class:`UsageError` to one line on stderr
and exit code 2 (docs/architecture.md).
"""

#: The package version (pyproject.toml carries the same; the CLI and shard metadata print it).
__version__ = "0.1.0"

from core.errors import InternalError, MpigenError, UsageError  # noqa: E402

__all__ = ["InternalError", "MpigenError", "UsageError", "__version__"]
