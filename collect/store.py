"""A trajectory store as zarr sees it: where it is, opening and checking it against the layout in
`collect.keys`, reading its committed entries, creating and removing it. Appending episodes, and the
crash-safety rules that creation and removal keep too, are `collect.writer`.

Where: a local directory (a `Path`), or a URL that fsspec understands (`s3://bucket/x.zarr`, `gs://...`,
`memory://x.zarr`, `file:///abs/x.zarr`), kept as its string. Code that must tell the two apart asks
`is_url`; a URL is never made a `Path` (that would fold its `//`). fsspec is imported on first use.

Checking: root attributes, the commit record, every array's dtype, shape and length. Every problem is
a one-line `DatasetError` that starts with the path (or URL).

zarr is used through its public synchronous API only (`zarr.open_group`, `Group`, `Array`): every
read, write or resize is one round trip to zarr's event loop, whose overhead (~5 ms, not I/O)
dominates small stores and appends. `for_each_array` makes the calls on different arrays from a few
threads at once, so their round trips overlap, as one gathered coroutine's would.
"""

from __future__ import annotations

import fcntl
import functools
import logging
import os
import shutil
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zarr
from zarr.storage import MemoryStore

from collect import keys
from collect.keys import DatasetError

log = logging.getLogger(__name__)

# Threads that wait on zarr's event loop for `for_each_array`: the loop does the work, so more threads
# than this only queue there (a store has 29 arrays, 39 with twins).
ARRAY_THREADS = 8


# --- where a store is ----------------------------------------------------------------------------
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


# --- zarr calls on many arrays at once -----------------------------------------------------------
@functools.cache
def _array_threads() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(ARRAY_THREADS, thread_name_prefix="collect-zarr")


def for_each_array(call: Callable, items: Sequence) -> list:
    """`call(item)` for every item (each touching its own arrays) from `ARRAY_THREADS` threads at once;
    the results in order, with the Exception a call raised in its place."""

    def guarded(item):
        try:
            return call(item)
        except Exception as err:  # reported by the caller, which knows what the item was
            return err

    return list(_array_threads().map(guarded, items))


# --- opening and checking ------------------------------------------------------------------------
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
    """The arrays a store may lack: the track facts (stores written before they existed) and the twin
    arrays (stores that record no twins, `twin_array_names`)."""
    return [f"{keys.META_GROUP}/{k}" for k in keys.TRACK_FACT_SPECS] + twin_array_names()


def twin_array_names() -> list[str]:
    """The arrays a store that records twins has, and any other lacks (all of them or none)."""
    return ([f"{keys.DATA_GROUP}/{k}" for k in keys.TWIN_DATA_SPECS]
            + [f"{keys.META_GROUP}/{k}" for k in keys.TWIN_META_SPECS])


def has_twin_arrays(arrays: dict) -> bool:
    """Whether the arrays of `open_arrays` are those of a store that records twins."""
    return twin_array_names()[0] in arrays


def _spec(name: str) -> tuple[tuple[int, ...], np.dtype]:
    group, key = name.split("/", 1)
    if group == keys.DATA_GROUP:
        return keys.DATA_SPECS.get(key) or keys.TWIN_DATA_SPECS[key]
    return (), (keys.META_SPECS.get(key) or keys.TRACK_FACT_SPECS.get(key) or keys.TWIN_META_SPECS.get(key)
                or np.dtype(np.int64))


def open_arrays(path: str | Path, group: zarr.Group, commit: dict) -> dict[str, zarr.Array]:
    """Every layout array, checked for dtype, shape and length against the commit; the optional ones
    (`optional_array_names`) only where the store has them, the twin arrays all or none."""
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
    twins = [name for name in twin_array_names() if name in arrays]
    if twins and len(twins) < len(twin_array_names()):
        missing = [name for name in twin_array_names() if name not in arrays]
        raise DatasetError(f"{path}: corrupt store, it records twins but array {missing[0]} is missing")
    return arrays


def read_all_committed(path: str | Path, arrays: dict[str, zarr.Array],
                       counts: dict[str, int]) -> dict[str, np.ndarray]:
    """The first `counts[name]` entries of each named array, read concurrently (`for_each_array`);
    unreadable chunks are a DatasetError naming the first array that failed."""
    items = list(counts.items())
    out = {}
    for (name, _), value in zip(items, for_each_array(lambda item: arrays[item[0]][: item[1]], items)):
        if isinstance(value, Exception):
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


# --- creating and removing ---------------------------------------------------------------------
def lock_store(path: Path) -> int:
    """An exclusive lock on the store directory itself (no lock file to confuse zarr), released
    by the kernel however the process ends."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DatasetError(f"{path}: another process is writing this dataset") from None
    return fd


def _sibling(path: Path, tag: str) -> Path:
    return path.parent / f".{path.name}.{tag}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def is_vacant(path: str | Path) -> bool:
    """Nothing a writer must keep is at `path`: nothing at all, an empty directory, or at a URL the
    remains of a killed creation or removal (see the module docstring)."""
    path = as_location(path)
    if is_url(path):
        return _url_state(path) in ("missing", "remains")
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


def _url_state(url: str) -> str:
    """What is at `url`: "store" (a root zarr.json), "missing" (nothing, or an empty directory),
    "remains" (objects of this layout but no root zarr.json) or "other"."""
    fs, root = url_fs(url)
    if fs.isfile(f"{root}/{ROOT_METADATA}"):
        return "store"
    if not fs.exists(root):
        return "missing"
    if not fs.isdir(root):
        return "other"
    found = [name.removeprefix(f"{root}/") for name in fs.find(root)]
    if not found:
        return "missing"
    return "remains" if all(_in_layout(key) for key in found) else "other"


def _in_layout(key: str) -> bool:
    """Whether a store key is a group, array or chunk object of this layout (the root zarr.json aside)."""
    if key in (f"{keys.DATA_GROUP}/{ROOT_METADATA}", f"{keys.META_GROUP}/{ROOT_METADATA}"):
        return True
    return any(key == f"{name}/{ROOT_METADATA}" or key.startswith(f"{name}/c/") for name in array_names())


def remove_dataset(path: str | Path) -> None:
    """Delete the dataset at `path` (for --overwrite): renamed aside first, so a kill midway leaves
    either the old dataset or nothing at the path (at a URL, see the module docstring). Refuses
    anything that is not a zarr store."""
    path = as_location(path)
    if is_url(path):
        _remove_url(path)
        return
    if not path.exists():
        return
    if path.is_dir() and not any(path.iterdir()):
        path.rmdir()
        return
    if not (path.is_dir() and (path / "zarr.json").is_file()):
        raise DatasetError(f"{path}: exists and is not a zarr store; refusing to overwrite it")
    fd = lock_store(path)
    try:
        trash = _sibling(path, "trash")
        path.rename(trash)
    finally:
        os.close(fd)
    shutil.rmtree(trash, ignore_errors=True)


def _remove_url(url: str) -> None:
    state = _url_state(url)
    if state == "missing":
        return
    if state == "other":
        raise DatasetError(f"{url}: exists and is not a zarr store; refusing to overwrite it")
    fs, root = url_fs(url)
    if state == "store":
        fs.rm_file(f"{root}/{ROOT_METADATA}")  # first: a kill midway then leaves remains, not a broken dataset
    fs.rm(root, recursive=True)


def _build_layout(group: zarr.Group, attrs: dict, twins: bool) -> None:
    """Every group and empty array of the layout in `group` (the twin arrays with `twins`), then its
    root `attrs`."""
    data, meta = group.create_group(keys.DATA_GROUP), group.create_group(keys.META_GROUP)
    per_step = {**keys.DATA_SPECS, **(keys.TWIN_DATA_SPECS if twins else {})}
    for key, (tail, dtype) in per_step.items():
        data.create_array(key, shape=(0, *tail), dtype=dtype, chunks=(keys.CHUNK_FRAMES, *tail))
    per_episode = {**keys.META_SPECS, keys.EPISODE_ENDS: np.dtype(np.int64), **(keys.TWIN_META_SPECS if twins else {})}
    for key, dtype in per_episode.items():
        meta.create_array(key, shape=(0,), dtype=dtype, chunks=(keys.CHUNK_EPISODES,))
    create_track_fact_arrays(meta, keys.TRACK_FACT_SPECS, 0)
    group.attrs.update(attrs)


def create_track_fact_arrays(meta: zarr.Group, names, length: int) -> dict[str, zarr.Array]:
    """The per-episode track fact arrays `names`, `length` long and reading TRACK_FACT_UNKNOWN until
    written (a store written before they existed gets them with its episodes unknown)."""
    return {
        f"{keys.META_GROUP}/{key}": meta.create_array(
            key, shape=(length,), dtype=keys.TRACK_FACT_SPECS[key], chunks=(keys.CHUNK_EPISODES,),
            fill_value=keys.TRACK_FACT_UNKNOWN[key],
        )
        for key in names
    }


def _layout_objects(attrs: dict, twins: bool) -> dict[str, bytes]:
    """The empty store's objects (metadata files by their keys), built in memory: a quarter of the
    time zarr takes to create the same arrays on disk, one file at a time."""
    objects = {}
    _build_layout(zarr.open_group(MemoryStore(objects), mode="w-", zarr_format=3), attrs, twins)
    return {key: buf.to_bytes() for key, buf in objects.items()}


def _create_at_url(url: str, attrs: dict, twins: bool) -> None:
    """The empty store copied to `url` with the root zarr.json written last."""
    objects = _layout_objects(attrs, twins)
    fs, root = url_fs(url)
    if fs.exists(root) and fs.find(root):
        log.info("%s: deleting what a killed creation or removal left", url)
        fs.rm(root, recursive=True)
    top = objects.pop(ROOT_METADATA)
    fs.pipe({f"{root}/{key}": value for key, value in objects.items()})
    fs.pipe_file(f"{root}/{ROOT_METADATA}", top)


def _write_objects(directory: Path, objects: dict[str, bytes]) -> None:
    """Write store objects as files under `directory` (a fresh one, renamed into place afterwards)."""
    for key, value in objects.items():
        target = directory / key
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(value)


def create_store(path: str | Path, attrs: dict, twins: bool = False) -> None:
    """A new empty store at `path` (which must be vacant, see `is_vacant`) with root `attrs` (format,
    schema and an empty commit are filled in), and the twin arrays with `twins`: built aside and renamed
    into place, or at a URL written with its root zarr.json last."""
    path = as_location(path)
    if not is_vacant(path):
        raise DatasetError(f"{path}: exists and is not empty; refusing to create a dataset there")
    full = {
        "format": keys.FORMAT,
        "schema_version": keys.SCHEMA_VERSION,
        "alignment": keys.ALIGNMENT,
        **attrs,
        "commit": {"num_episodes": 0, "num_frames": 0},
    }
    if is_url(path):
        _create_at_url(path, full, twins)
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a file where a folder must be, no permission: a bad --out, not a failure
        raise DatasetError(f"{path}: cannot create the dataset there ({err.strerror or err}: {err.filename})") from None
    for tag in ("creating", "trash"):  # left by a kill while creating or overwriting
        for stale in path.parent.glob(f".{path.name}.{tag}-*"):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = _sibling(path, "creating")
    try:
        tmp.mkdir()
        _write_objects(tmp, _layout_objects(full, twins))
        os.replace(tmp, path)  # replaces an empty directory at path, too
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, OSError) and not is_vacant(path):
            raise DatasetError(f"{path}: another process created a dataset here meanwhile; "
                               "run the command again to resume or check it") from None
        raise
