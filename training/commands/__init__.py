"""Command modules of training/ (``mpigen train``)."""

__all__ = ["train"]
