"""Opening a trajectory store and checking it against the layout in `collect.keys`: root attributes,
the commit record, every array's dtype, shape and length. Every problem is a one-line `DatasetError`
that starts with the path (or URL, see `collect.location`). What the commit record means is in
`collect.store`.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import zarr
from zarr.core.sync import sync as zarr_sync

from collect import keys
from collect.errors import DatasetError
from collect.location import as_location, is_url, storage_options, url_fs

ROOT_METADATA = "zarr.json"  # the root group's metadata object, which holds the commit record


def open_group(path: str | Path, mode: str = "r") -> tuple[zarr.Group, dict]:
    """Open the store's root group and check that it is a trajectory dataset this code reads;
    returns (group, root attrs)."""
    path = as_location(path)
    if is_url(path):
        fs, root = url_fs(path)
        exists, is_dir, has_root = fs.exists(root), fs.isdir(root), fs.isfile(f"{root}/{ROOT_METADATA}")
        options = {"storage_options": storage_options(path)}
    else:
        exists, is_dir, has_root = path.exists(), path.is_dir(), (path / ROOT_METADATA).is_file()
        options = {}
    if not exists:
        raise DatasetError(f"{path}: no dataset here (the path does not exist)")
    if not is_dir:
        raise DatasetError(f"{path}: not a dataset (not a directory)")
    if not has_root:
        raise DatasetError(f"{path}: not a zarr store (no zarr.json)")
    try:
        group = zarr.open_group(str(path), mode=mode, zarr_format=3, **options)
        attrs = group.attrs.asdict()
    except Exception as err:  # zarr raises many kinds on bad metadata; all mean the same here
        raise DatasetError(f"{path}: corrupt store, unreadable root metadata ({_one_line(err)})") from None
    if attrs.get("format") != keys.FORMAT:
        raise DatasetError(f"{path}: not a linetracer trajectory dataset (attrs format is {attrs.get('format')!r})")
    if attrs.get("schema_version") != keys.SCHEMA_VERSION:
        raise DatasetError(
            f"{path}: dataset schema version {attrs.get('schema_version')!r} is not the supported "
            f"{keys.SCHEMA_VERSION}"
        )
    commit = attrs.get("commit")
    if not (isinstance(commit, dict) and _is_count(commit.get("num_episodes")) and _is_count(commit.get("num_frames"))):
        raise DatasetError(f"{path}: corrupt store, bad commit record {commit!r}")
    for name in ("runs", "vocab"):
        if name not in attrs:
            raise DatasetError(f"{path}: corrupt store, root attrs lack {name!r}")
    return group, attrs


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}"[:300]


def array_names() -> list[str]:
    """Every array of the layout, as `group/key` paths."""
    return (
        [f"{keys.DATA_GROUP}/{k}" for k in keys.DATA_SPECS]
        + [f"{keys.META_GROUP}/{k}" for k in keys.META_SPECS]
        + [f"{keys.META_GROUP}/{keys.EPISODE_ENDS}"]
        + optional_array_names()
    )


def optional_array_names() -> list[str]:
    """The arrays that stores written before they existed lack (the track facts)."""
    return [f"{keys.META_GROUP}/{k}" for k in keys.TRACK_FACT_SPECS]


def _spec(name: str) -> tuple[tuple[int, ...], np.dtype]:
    group, key = name.split("/", 1)
    if group == keys.DATA_GROUP:
        return keys.DATA_SPECS[key]
    return (), (keys.META_SPECS.get(key) or keys.TRACK_FACT_SPECS.get(key) or np.dtype(np.int64))


def open_arrays(path: str | Path, group: zarr.Group, commit: dict) -> dict[str, zarr.Array]:
    """Every layout array, checked for dtype, shape and length against the commit; the optional ones
    (`optional_array_names`) only where the store has them."""
    arrays = {}
    n, e = commit["num_frames"], commit["num_episodes"]
    optional = set(optional_array_names())
    for name in array_names():
        try:
            arr = group[name]
        except KeyError:
            if name in optional:
                continue
            raise DatasetError(f"{path}: corrupt store, array {name} is missing") from None
        except Exception as err:
            raise DatasetError(f"{path}: corrupt store, array {name} is unreadable ({_one_line(err)})") from None
        if not isinstance(arr, zarr.Array):
            raise DatasetError(f"{path}: corrupt store, {name} is not an array")
        tail, dtype = _spec(name)
        if arr.dtype != dtype or tuple(arr.shape[1:]) != tail:
            raise DatasetError(
                f"{path}: corrupt store, {name} is {arr.dtype}{tuple(arr.shape)}, expected {dtype} (N, {tail})"
            )
        need = n if name.startswith(keys.DATA_GROUP + "/") else e
        if arr.shape[0] < need:
            raise DatasetError(
                f"{path}: corrupt store, {name} holds {arr.shape[0]} entries but {need} are committed"
            )
        arrays[name] = arr
    return arrays


def read_all_committed(path: str | Path, arrays: dict[str, zarr.Array],
                       counts: dict[str, int]) -> dict[str, np.ndarray]:
    """The first `counts[name]` entries of each named array, loaded in one round trip to zarr's event
    loop (its overhead per call, ~5 ms, not I/O, dominates small stores); unreadable chunks are a
    DatasetError naming the first array that failed."""

    async def read_all() -> list:
        return await asyncio.gather(
            *(arrays[name].async_array.getitem(slice(0, count)) for name, count in counts.items()),
            return_exceptions=True,
        )

    out = {}
    for (name, _), value in zip(counts.items(), zarr_sync(read_all())):
        if isinstance(value, BaseException):
            if not isinstance(value, Exception):  # KeyboardInterrupt and the like
                raise value
            raise DatasetError(f"{path}: corrupt store, cannot read {name} ({_one_line(value)})") from None
        out[name] = np.asarray(value)
    return out


def read_committed(path: str | Path, arr: zarr.Array, name: str, count: int) -> np.ndarray:
    """The first `count` entries of one array (see `read_all_committed`)."""
    return read_all_committed(path, {name: arr}, {name: count})[name]


def check_episode_ends(path: str | Path, ends: np.ndarray, num_frames: int) -> None:
    if len(ends) and (ends[0] < 1 or np.any(np.diff(ends) < 1) or ends[-1] != num_frames):
        raise DatasetError(
            f"{path}: corrupt store, meta/{keys.EPISODE_ENDS} is not increasing to the committed "
            f"{num_frames} frames (ends at {int(ends[-1])})"
        )
    if not len(ends) and num_frames:
        raise DatasetError(f"{path}: corrupt store, {num_frames} frames committed without episodes")
