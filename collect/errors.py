"""Errors of the collect package (kept free of zarr so that recording workers import it cheaply)."""


class DatasetError(ValueError):
    """A dataset path that cannot be used: missing, corrupt, locked, or of another config.
    The message is one line that starts with the path."""
