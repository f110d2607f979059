"""Command modules of experts/ (`mpigen plan`)."""

__all__: list[str] = []
