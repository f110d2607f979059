"""CLI commands of datagen: generate, stats, validate (each: add_arguments(parser), run(args) -> int)."""

__all__ = ["generate", "stats", "validate"]
