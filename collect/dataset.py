"""Reading trajectory datasets for training: episodes, train/validation splits, and windows of T
consecutive steps that never cross an episode boundary.

    ds = open_dataset("data/lt.zarr")  # or a URL: "s3://bucket/lt.zarr" (see collect.store)
    train_ids, val_ids = ds.split(val_fraction=0.2, seed=0)
    windows = ds.windows(train_ids, length=16)
    frames, actions = windows.get(0)  # (16, 8, 12) uint8, (16, 2) float32

Everything committed is loaded into memory (8x12 uint8 frames make even a million steps ~150 MB);
nothing past the store's commit record is read.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from collect import keys
from collect.keys import DatasetError
from collect.store import as_location, check_episode_ends, open_arrays, open_group, read_all_committed
from collect.twins import ProbeEvent, probe_events


def open_dataset(path: str | Path) -> Dataset:
    """Load the committed episodes of the store at `path` (a local path or a URL fsspec understands);
    a missing or corrupt store is a one-line `DatasetError` naming the path and the problem."""
    path = as_location(path)
    group, attrs = open_group(path, mode="r")
    commit = attrs["commit"]
    arrays = open_arrays(path, group, commit)
    n, e = commit["num_frames"], commit["num_episodes"]
    data, meta = {}, {}
    counts = {name: n if name.startswith(keys.DATA_GROUP + "/") else e for name in arrays}
    for name, values in read_all_committed(path, arrays, counts).items():
        sub, key = name.split("/", 1)
        (data if sub == keys.DATA_GROUP else meta)[key] = values
    check_episode_ends(path, meta[keys.EPISODE_ENDS], n)
    ends = meta[keys.EPISODE_ENDS]
    lengths = np.diff(ends, prepend=0)
    if not np.array_equal(data[keys.EPISODE_INDEX], np.repeat(np.arange(e), lengths)):
        raise DatasetError(f"{path}: corrupt store, data/{keys.EPISODE_INDEX} disagrees with meta/{keys.EPISODE_ENDS}")
    return Dataset(path, data, meta, attrs)


class Dataset:
    """The committed episodes of a store, in memory.

    `data[key]` are (N, ...) arrays over all steps (keys in `collect.keys`), `meta[key]` (E,) arrays
    over episodes; `attrs` the store's root attributes (config of every collection run, vocabularies);
    `path` a `Path`, or the URL string of a store on object storage.
    """

    def __init__(self, path: str | Path, data: dict[str, np.ndarray], meta: dict[str, np.ndarray], attrs: dict) -> None:
        self.path = path
        self.data = data
        self.meta = meta
        self.attrs = attrs
        self.episode_ends = meta[keys.EPISODE_ENDS]  # (E,) cumulative
        self.episode_starts = np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)  # (E,)
        self._fingerprint: str | None = None

    # --- sizes and names ------------------------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        return int(len(self.episode_ends))

    @property
    def num_frames(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return self.episode_ends - self.episode_starts  # (E,)

    @property
    def vocab(self) -> dict[str, list[str]]:
        return self.attrs["vocab"]

    @property
    def episode_variants(self) -> list[str]:
        """Variant name of every episode."""
        names = self.vocab[keys.VOCAB_VARIANT]
        return [names[i] for i in self.meta[keys.VARIANT]]

    @property
    def variants(self) -> list[str]:
        """Variants that have episodes, in order of first appearance."""
        return list(dict.fromkeys(self.episode_variants))

    @property
    def runs(self) -> list[dict]:
        """Every collection run: its config, package versions and planned episode count."""
        return self.attrs["runs"]

    @property
    def has_twins(self) -> bool:
        """Whether the store records twin drives (its data holds `keys.TWIN_DATA_SPECS`, see collect/twins.py)."""
        return keys.IMAGE_TWIN in self.data

    @property
    def planned_episodes(self) -> int:
        return sum(run["num_episodes"] for run in self.runs)

    @property
    def complete(self) -> bool:
        return self.num_episodes >= self.planned_episodes

    def __len__(self) -> int:
        return self.num_episodes

    def __repr__(self) -> str:
        return f"Dataset({str(self.path)!r}, episodes={self.num_episodes}, frames={self.num_frames})"

    # --- episodes -------------------------------------------------------------------------------
    def _check_episode(self, i: int) -> int:
        if not -self.num_episodes <= i < self.num_episodes:
            raise IndexError(f"{self.path}: episode {i} out of range (0..{self.num_episodes - 1})")
        return i % self.num_episodes

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """All per-step arrays of episode `i` (views, (T, ...))."""
        i = self._check_episode(i)
        lo, hi = int(self.episode_starts[i]), int(self.episode_ends[i])
        return {key: arr[lo:hi] for key, arr in self.data.items()}

    def episode_info(self, i: int) -> dict:
        """Facts about episode `i`: variant, track, seeds, laps, line losses, run, start, length and the
        track facts (line width, dashes, tightest turn, forks, crossings) and the cue sides where the store
        has them."""
        i = self._check_episode(i)
        m, v = self.meta, self.vocab
        return {
            "episode": i,
            "variant": v[keys.VOCAB_VARIANT][m[keys.VARIANT][i]],
            "track": v[keys.VOCAB_TRACK][m[keys.TRACK][i]],
            "seed": int(m[keys.SEED][i]),
            "track_seed": int(m[keys.TRACK_SEED][i]),
            "lap_completed": bool(m[keys.LAP_COMPLETED][i]),
            "laps": int(m[keys.LAPS][i]),
            "line_losses": int(m[keys.LINE_LOSSES][i]),
            "run": int(m[keys.RUN][i]),
            "start": int(self.episode_starts[i]),
            "length": int(self.episode_ends[i] - self.episode_starts[i]),
            # What its track draws; absent from stores written before these keys existed.
            **{key: m[key][i].item() for key in keys.TRACK_FACT_SPECS if key in m},
            # Its pairs' cue sides as a bit mask (collect.twins.cue_sides), in a store that records twins.
            **({keys.CUE_SIDES: int(m[keys.CUE_SIDES][i])} if keys.CUE_SIDES in m else {}),
        }

    def probe_events(self, i: int) -> list[ProbeEvent]:
        """The probe onsets of episode `i` (`collect.twins.probe_events`): [] in a store without twins."""
        i = self._check_episode(i)
        return probe_events(self.episode(i), i) if self.has_twins else []

    def track_file(self, variant: str) -> dict:
        """The JSON object of a .json variant's track as it was recorded (`robot.Track.from_dict` builds
        it): the dataset's own copy, so the file itself is not needed. KeyError for other variants."""
        for run in reversed(self.runs):
            files = run["config"].get("track_files", {})
            if variant in files:
                return files[variant]
        raise KeyError(f"{self.path}: variant {variant!r} is not a .json variant of this dataset")

    # --- splits and windows ---------------------------------------------------------------------
    def split(self, val_fraction: float = 0.2, seed: int = 0, by: str = "episode",
              val_variants: list[str] | tuple[str, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(train episode ids, validation episode ids), sorted int64 arrays.

        by="episode": in every variant, round(val_fraction * its episodes) episodes (at least one when
        the variant has two or more and val_fraction > 0) drawn with `seed` go to validation.
        by="variant": all episodes of `val_variants` go to validation (when not given, round(val_fraction
        * variants), at least one, drawn with `seed`), so validation measures transfer to unseen lines.
        """
        if by not in ("episode", "variant"):
            raise ValueError(f"split: by must be 'episode' or 'variant', got {by!r}")
        if not 0 <= val_fraction < 1:
            raise ValueError(f"split: val_fraction must be in [0, 1), got {val_fraction}")
        rng = np.random.default_rng(seed)
        variants = np.array(self.episode_variants, dtype=object)
        val = np.zeros(self.num_episodes, dtype=bool)
        if by == "episode":
            if val_variants is not None:
                raise ValueError("split: val_variants needs by='variant'")
            for name in self.variants:
                ids = np.flatnonzero(variants == name)
                k = int(round(val_fraction * len(ids)))
                if val_fraction > 0 and len(ids) >= 2:
                    k = min(max(k, 1), len(ids) - 1)
                val[rng.permutation(ids)[:k]] = True
        else:
            if val_variants is None:
                k = min(max(int(round(val_fraction * len(self.variants))), 1), len(self.variants))
                val_variants = [self.variants[j] for j in sorted(rng.permutation(len(self.variants))[:k])]
            unknown = [v for v in val_variants if v not in self.variants]
            if unknown:
                raise ValueError(f"split: val_variants {unknown} not in the dataset (it has {self.variants})")
            val = np.isin(variants, list(val_variants))
        train_ids, val_ids = np.flatnonzero(~val), np.flatnonzero(val)
        if not len(train_ids):
            raise ValueError(f"split: no training episodes left (by={by!r}, val_fraction={val_fraction})")
        return train_ids.astype(np.int64), val_ids.astype(np.int64)

    def windows(self, episode_ids: np.ndarray | list[int] | None = None, length: int = 16,
                stride: int = 1) -> Windows:
        """Every window of `length` consecutive steps inside one of `episode_ids` (all by default),
        starting every `stride` steps from each episode's first step."""
        if length < 1 or stride < 1:
            raise ValueError(f"windows: length and stride must be >= 1, got length={length}, stride={stride}")
        ids = np.arange(self.num_episodes) if episode_ids is None else np.asarray(episode_ids, dtype=np.int64)
        if len(ids) and (ids.min() < 0 or ids.max() >= self.num_episodes):
            raise IndexError(f"windows: episode ids must be in 0..{self.num_episodes - 1}")
        pairs = [
            np.stack([np.full(len(starts), e), starts], axis=1)
            for e in ids
            for starts in [np.arange(0, int(self.episode_lengths[e]) - length + 1, stride)]
        ]
        index = np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), dtype=np.int64)  # (M, 2)
        return Windows(self, index, length)

    # --- identity -------------------------------------------------------------------------------
    def array_hashes(self) -> dict[str, str]:
        """{data/ or meta/ key: the first 16 hex digits of the sha256 of its committed bytes}: where two
        datasets of different fingerprints part (`linetracer-inspect --hashes`)."""
        out = {}
        for prefix, group in (("meta/", self.meta), ("data/", self.data)):
            for key in sorted(group):
                arr = np.ascontiguousarray(group[key])
                out[prefix + key] = hashlib.sha256(f"{arr.dtype.str}:{arr.shape}".encode() + arr.tobytes()).hexdigest()[:16]
        return out

    def episode_hashes(self, i: int) -> dict[str, str]:
        """{data key: the first 16 hex digits of the sha256 of episode `i`'s frames of it}."""
        return {key: hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()[:16]
                for key, arr in sorted(self.episode(i).items())}

    def fingerprint(self) -> str:
        """A stable hex digest of what the dataset holds: how each run recorded (its config without the
        planned episode count, which may still grow), the vocabularies and every committed array's
        bytes but the track facts' (`keys.TRACK_FACT_SPECS`). Equal fingerprints mean equal training data
        (checkpoints record it).

        The track facts are left out because the configs already determine them (they describe each
        episode's track, which its variant, track seed and family fix), and because hashing them would
        change the fingerprint of every dataset whose config predates them."""
        if self._fingerprint is None:
            h = hashlib.sha256()
            ident = {
                "schema_version": self.attrs["schema_version"],
                "runs": [{k: v for k, v in run["config"].items() if k != "episodes"} for run in self.runs],
                "vocab": self.vocab,
            }
            h.update(json.dumps(ident, sort_keys=True).encode())
            for group in (self.meta, self.data):
                for key in sorted(k for k in group if k not in keys.TRACK_FACT_SPECS):
                    arr = np.ascontiguousarray(group[key])
                    h.update(f"{key}:{arr.dtype.str}:{arr.shape}".encode())
                    h.update(arr.tobytes())
            self._fingerprint = h.hexdigest()
        return self._fingerprint


@dataclass
class Windows:
    """Windows of `length` steps: `index[j] = (episode, start within the episode)`."""

    dataset: Dataset
    index: np.ndarray  # (M, 2) int64
    length: int

    def __post_init__(self) -> None:
        # (M,) global step index of each window's first step
        self.starts = self.dataset.episode_starts[self.index[:, 0]] + self.index[:, 1]

    def __len__(self) -> int:
        return int(len(self.index))

    def get(self, j: int, key: str | None = None) -> tuple[np.ndarray, np.ndarray] | np.ndarray:
        """Window `j`: (frames (T, 8, 12) uint8, actions (T, 2) float32), or the one array `key`.
        actions[t] is executed after frames[t]: frames[t + 1] follows from frames[:t + 1], actions[:t + 1]."""
        if not -len(self) <= j < len(self):
            raise IndexError(f"window {j} out of range (0..{len(self) - 1})")
        lo = int(self.starts[j])
        sl = slice(lo, lo + self.length)
        d = self.dataset.data
        if key is not None:
            return d[key][sl]
        return d[keys.IMAGE][sl], d[keys.ACTION][sl]

    __getitem__ = get

    def batch(self, js: np.ndarray | list[int], key: str | None = None):
        """Windows `js` stacked: (frames (B, T, 8, 12), actions (B, T, 2)), or the one array `key`."""
        rows = self.starts[np.asarray(js, dtype=np.int64)][:, None] + np.arange(self.length)  # (B, T)
        d = self.dataset.data
        if key is not None:
            return d[key][rows]
        return d[keys.IMAGE][rows], d[keys.ACTION][rows]
