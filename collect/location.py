"""Where a dataset lives: a local directory (a `Path`), or a URL that fsspec understands
(`s3://bucket/x.zarr`, `gs://...`, `memory://x.zarr`, `file:///abs/x.zarr`), kept as its string.

Code that must tell the two apart asks `is_url`; a URL is never made a `Path` (that would fold its
`//`). fsspec is imported on first use: recording workers import `collect` and never touch a store.
"""

from __future__ import annotations

from pathlib import Path


def is_url(path: str | Path) -> bool:
    return "://" in str(path)


def as_location(path: str | Path) -> str | Path:
    """A URL as its string, anything else as a `Path`."""
    return str(path) if is_url(path) else Path(path)


def storage_options(url: str) -> dict:
    """fsspec options for `url`. fsspec's local filesystem (file://) writes into missing directories
    only when asked to; object stores have no directories to make."""
    from fsspec.utils import get_protocol

    return {"auto_mkdir": True} if get_protocol(url) in ("file", "local") else {}


def url_fs(url: str):
    """(fsspec filesystem, the store's path on it) for `url`, with fresh listings: fsspec caches them,
    and another process (the collecting writer) may have changed the store since."""
    from fsspec.core import url_to_fs

    fs, root = url_to_fs(url, **storage_options(url))
    fs.invalidate_cache()
    return fs, root.rstrip("/")
