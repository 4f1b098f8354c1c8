"""`StoreWriter`: the crash-safe episode writer of a zarr v3 trajectory store, at a local path or a URL.
Opening, checking, creating and removing a store are `collect.store`; the rules below hold for all.

Commit protocol (one or a few episodes at a time; the collecting parent is the only writer):
  1. grow every `data/*` array and every per-episode `meta/*` array and write the episodes into them;
  2. grow `meta/episode_ends` and write the episodes' cumulative end indices;
  3. rewrite the root `zarr.json` with `attrs["commit"] = {"num_episodes", "num_frames"}`.
Each file zarr writes is atomic (a temporary file renamed over the old one), but a step touches many
files, so a SIGKILL can leave arrays longer than the commit, or `meta/episode_ends` grown but still
holding its fill value. Step 3 is a single-file replace: the commit record is the one thing readers
trust, and `meta/episode_ends` up to it. A writer opening a store first cuts every array back to the
commit. A new store is built in a hidden sibling directory and renamed into place, so a kill during
creation leaves nothing at the path. (Atomic renames protect against killed processes; zarr does not
fsync, so a power loss may still lose recently written files.)

At a URL (see `collect.store`: s3://, gs://, memory://, file://) there is no rename of a directory and
no flock, so:
- There is no writer lock: one writer at a time per URL is the user's responsibility (two writers
  appending to one store corrupt it). Readers need no lock.
- A new store is written in place: its empty layout is built in memory and copied object by object,
  the root `zarr.json` last. Until that object exists the URL holds no dataset; what a kill leaves
  before it (only group, array and chunk objects of this layout) is deleted by the next writer, which
  then creates the store again. `--overwrite` deletes the root `zarr.json` first and then the rest
  (`rm(recursive=True)`), so a kill midway leaves remains of the same kind.
- Commits keep the order above; step 3 is one write of the root `zarr.json`, the last object written.
  An object store (S3, GCS) writes each object whole, so a kill leaves either the old or the new
  commit record, and the cut-back on open repairs the rest as for local stores. fsspec's local
  filesystem (file://) writes files in place, not atomically: use a plain path for a local dataset.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import zarr

from collect import keys
from collect.keys import DatasetError
from collect.record import RECORDED_KEYS, EpisodeRecord
from collect.store import (
    as_location, check_episode_ends, create_store, create_track_fact_arrays, for_each_array, has_twin_arrays, is_url,
    lock_store, open_arrays, open_group, read_committed,
)
from collect.twins import no_twins

log = logging.getLogger(__name__)


class StoreWriter:
    """Appends committed episodes to a store; `create` or `open` it, then `append` and `close`."""

    def __init__(self, path: str | Path, group: zarr.Group, attrs: dict, lock_fd: int | None) -> None:
        self.path = path
        self._group = group
        self._attrs = attrs
        self._lock_fd = lock_fd  # None at a URL, which has no lock
        self._closed = False
        self._arrays = open_arrays(path, group, attrs["commit"])
        self.has_twins = has_twin_arrays(self._arrays)
        self.num_episodes = attrs["commit"]["num_episodes"]
        self.num_frames = attrs["commit"]["num_frames"]

    # --- opening ---------------------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, attrs: dict, twins: bool = False) -> StoreWriter:
        """A new empty store at `path` (see `collect.store.create_store`; recording twins with `twins`),
        open for appending."""
        create_store(path, attrs, twins)
        return cls.open(path)

    @classmethod
    def open(cls, path: str | Path) -> StoreWriter:
        """Open an existing store for appending: lock it (not at a URL), check it, cut it back to its
        commit."""
        path = as_location(path)
        fd = None
        if not is_url(path):
            open_group(path, mode="r")  # a missing or foreign path is reported before locking it
            fd = lock_store(path)
        try:
            group, attrs = open_group(path, mode="r+")
            writer = cls(path, group, attrs, fd)
            writer._discard_uncommitted()
        except BaseException:
            if fd is not None:
                os.close(fd)
            raise
        return writer

    def _discard_uncommitted(self) -> None:
        """Cut arrays back to the commit (what a kill mid-append leaves) and drop zarr's temp files."""
        ends = read_committed(self.path, self._arrays[_ends_name()], _ends_name(), self.num_episodes)
        check_episode_ends(self.path, ends, self.num_frames)  # before cutting anything
        cut = [name for name, arr in self._arrays.items()
               if arr.shape[0] > (self.num_frames if name.startswith(keys.DATA_GROUP + "/") else self.num_episodes)]
        self.trim()
        if cut:
            log.info("%s: cut %d arrays back to the last commit", self.path, len(cut))
        if not is_url(self.path):  # zarr's fsspec store writes whole objects, no temp files
            for partial in self.path.rglob("*.partial"):
                partial.unlink(missing_ok=True)

    # --- attributes ------------------------------------------------------------------------------
    @property
    def attrs(self) -> dict:
        return json.loads(json.dumps(self._attrs))

    def update_attrs(self, changes: dict) -> None:
        """Rewrite root attributes (one atomic file write); never use it for "commit"."""
        if "commit" in changes:
            raise ValueError("StoreWriter.update_attrs: the commit record is written by append() only")
        self._attrs.update(changes)
        self._group.attrs.update(changes)

    # --- appending -------------------------------------------------------------------------------
    def append(self, records: EpisodeRecord | Sequence[EpisodeRecord]) -> None:
        """Write episodes and commit them together (see the module docstring for the order)."""
        records = [records] if isinstance(records, EpisodeRecord) else list(records)
        if not records:
            return
        self._add_track_fact_arrays()
        vocab = self._attrs["vocab"]
        n0, e0 = self.num_frames, self.num_episodes
        parts: dict[str, list[np.ndarray]] = {}
        ends = []
        for offset, record in enumerate(records):
            record.validate()
            e = e0 + offset
            if record.episode_index not in (-1, e):
                raise ValueError(f"{self.path}: episode {record.episode_index} arrives out of order (next is {e})")
            for name, value in self._episode_arrays(record, e, vocab, self.has_twins).items():
                parts.setdefault(name, []).append(value)
            ends.append((ends[-1] if ends else n0) + len(record))
        values = {name: np.concatenate(v) for name, v in parts.items()}
        self._write_all({name: (n0 if name.startswith(keys.DATA_GROUP) else e0, v) for name, v in values.items()})
        self._write_all({_ends_name(): (e0, np.array(ends, dtype=np.int64))})
        commit = {"num_episodes": e0 + len(records), "num_frames": ends[-1]}
        self._group.attrs.update({"vocab": vocab, "commit": commit})  # the commit point
        self._attrs["commit"] = commit
        self.num_episodes, self.num_frames = commit["num_episodes"], commit["num_frames"]

    def _add_track_fact_arrays(self) -> None:
        """Give a store written before the track facts existed their arrays (its episodes unknown), at
        its first append: merely opening or resuming a complete store changes nothing."""
        missing = [key for key in keys.TRACK_FACT_SPECS if f"{keys.META_GROUP}/{key}" not in self._arrays]
        if not missing:
            return
        self._arrays.update(create_track_fact_arrays(self._group[keys.META_GROUP], missing, self.num_episodes))
        listed = self._attrs.get("keys", {})
        if isinstance(listed, dict) and keys.META_GROUP in listed:
            meta = [*listed[keys.META_GROUP], *(k for k in missing if k not in listed[keys.META_GROUP])]
            self.update_attrs({"keys": {**listed, keys.META_GROUP: meta}})
        log.info("%s: added the per-episode track facts (%s), unknown for its %d episodes",
                 self.path, ", ".join(missing), self.num_episodes)

    @staticmethod
    def _episode_arrays(record: EpisodeRecord, episode: int, vocab: dict, twins: bool) -> dict[str, np.ndarray]:
        """Every array's rows for one episode, labels mapped to the dataset's vocabularies; with `twins`
        the twin arrays too (`collect.twins.no_twins` for an episode that recorded none)."""
        n = len(record)
        if record.has_twins and not twins:
            raise ValueError(f"episode {record.episode_index} has twins, and the store records none")
        line_map = np.array([_vocab_index(vocab[keys.VOCAB_LINE], s) for s in record.line_names], dtype=np.int16)
        junction_map = np.array(
            [_vocab_index(vocab[keys.VOCAB_JUNCTION], s) for s in record.junction_names] + [keys.NO_JUNCTION],
            dtype=np.int16,
        )  # index -1 picks the trailing NO_JUNCTION
        values = {f"{keys.DATA_GROUP}/{k}": record.data[k] for k in RECORDED_KEYS}
        values[f"{keys.DATA_GROUP}/{keys.LABEL_LINE}"] = line_map[record.data[keys.LABEL_LINE]]
        values[f"{keys.DATA_GROUP}/{keys.LABEL_JUNCTION}"] = junction_map[record.data[keys.LABEL_JUNCTION]]
        values[f"{keys.DATA_GROUP}/{keys.EPISODE_INDEX}"] = np.full(n, episode, dtype=np.int64)
        values[f"{keys.DATA_GROUP}/{keys.FRAME_INDEX}"] = np.arange(n, dtype=np.int64)
        meta = {
            keys.VARIANT: _vocab_index(vocab[keys.VOCAB_VARIANT], record.variant),
            keys.TRACK: _vocab_index(vocab[keys.VOCAB_TRACK], record.track),
            keys.SEED: record.seed,
            keys.TRACK_SEED: record.track_seed,
            keys.LAP_COMPLETED: record.lap_completed,
            keys.LAPS: record.laps,
            keys.LINE_LOSSES: record.line_losses,
            keys.RUN: record.run,
        }
        for key, value in meta.items():
            values[f"{keys.META_GROUP}/{key}"] = np.array([value], dtype=keys.META_SPECS[key])
        for key, dtype in keys.TRACK_FACT_SPECS.items():
            value = record.track_facts.get(key, keys.TRACK_FACT_UNKNOWN[key])
            values[f"{keys.META_GROUP}/{key}"] = np.array([value], dtype=dtype)
        if twins:
            own = record.data if record.has_twins else no_twins(record.data[keys.IMAGE])
            values.update({f"{keys.DATA_GROUP}/{k}": own[k] for k in keys.TWIN_DATA_SPECS})
            values[f"{keys.META_GROUP}/{keys.CUE_SIDES}"] = np.array([record.cue_sides], dtype=np.int64)
        return values

    def _write_all(self, writes: dict[str, tuple[int, np.ndarray]]) -> None:
        """Write values at start in each named array, the arrays concurrently (`for_each_array`: zarr's
        overhead per call, not I/O, dominates small appends). An array too short first grows by a whole
        block of chunks, so most appends rewrite no array metadata; `close` trims."""
        grow = {}
        for name, (start, v) in writes.items():
            end, length = start + len(v), self._arrays[name].shape[0]
            if end > length:
                block = keys.GROW_FRAMES if name.startswith(keys.DATA_GROUP + "/") else keys.GROW_EPISODES
                grow[name] = (-(-end // block) * block, *v.shape[1:])

        def grow_and_write(item: tuple[str, tuple[int, np.ndarray]]) -> None:
            name, (start, v) = item
            arr = self._arrays[name]
            if name in grow:
                arr.resize(grow[name])  # in place: updates arr's metadata
            arr[start:start + len(v)] = v

        for error in for_each_array(grow_and_write, list(writes.items())):
            if error is not None:
                raise error

    def trim(self) -> None:
        """Cut every array to the committed length (what plain zarr readers then see)."""
        for name, arr in self._arrays.items():
            keep = self.num_frames if name.startswith(keys.DATA_GROUP + "/") else self.num_episodes
            if arr.shape[0] != keep:
                arr.resize((keep, *arr.shape[1:]))

    def close(self) -> None:
        """Trim the arrays and release the lock."""
        if not self._closed:
            self._closed = True
            try:
                self.trim()
            finally:
                if self._lock_fd is not None:
                    os.close(self._lock_fd)
                    self._lock_fd = None

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ends_name() -> str:
    return f"{keys.META_GROUP}/{keys.EPISODE_ENDS}"


def _vocab_index(vocab: list[str], name: str) -> int:
    """Position of `name` in a vocabulary, appending it when new (vocabularies only grow)."""
    if name not in vocab:
        vocab.append(name)
    return vocab.index(name)
