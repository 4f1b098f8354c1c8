"""What a collection records and in which order: `CollectConfig` (its fields are `linetracer-collect`'s
flags) and the plan it makes, which episode sits at which index, with which seeds, and how a command's
config is reconciled with a dataset already at --out (resume, extend, append, or refuse).

Order: a collection run of E episodes per variant over variants (v_0..v_{V-1}) commits episode
i * V + j as variant v_j's i-th episode of that run (interleaved), so a partial dataset stays balanced
and growing --episodes only appends. The store's plan is its runs' plans one after another.

Seeds: variant v's k-th episode in the whole dataset gets the episode seed
`SeedSequence([seed, crc32(v), k]).generate_state(1)[0]`; it depends on nothing else (not the worker
that records it, not the other variants listed). The env is reset with it, and the controller seed and
the track seed of a `random` or `procedural` episode are drawn from `SeedSequence(episode seed)`.

Free of zarr: recording workers import it for `EpisodeTask`.
"""

from __future__ import annotations

import datetime
import json
import math
import zlib
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Literal

import numpy as np

from collect import keys
from collect.keys import DatasetError
from collect.twins import TWIN_VARIANT
from robot import (SEEDED_TRACK_NAMES, TRACK_NAMES, ControllerConfig, FamilyConfig, SimConfig, Track, TrackError,
                   controller_config)
from robot.cue import CueDelayConfig, cue_controller_config
from robot.tracks import is_track_file

DEFAULT_VARIANTS = "base,variant1,variant2,variant3,junction"
MAX_WORKERS = 64

# Fields that say where and how to record, not what: they never make two datasets differ.
_RUNTIME_FIELDS = ("out", "workers", "backend", "ray_address", "commit_interval_s", "append", "overwrite", "progress")
BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class CollectConfig:
    """Record line-tracer trajectory datasets (zarr v3) by driving the car with its line-following
    controller: `--episodes` episodes of `--steps` control steps (0.02 s each) for every variant.

    Re-running the same command resumes an interrupted collection and does nothing once complete.
    """

    out: str
    """Dataset directory (a zarr v3 store), or a URL fsspec understands (s3://bucket/lt.zarr; one writer
    at a time there, see collect/writer.py); created if missing, resumed if it holds this config."""
    variants: str = DEFAULT_VARIANTS
    """Comma-separated track variants, from: base, variant1, variant2, variant3, junction, random,
    procedural, cue_delay, and .json track files (robot.Track.to_dict layout; a file is the variant named by
    its stem, its JSON is stored in the dataset config). A store created with cue_delay records twin drives
    (see collect/twins.py)."""
    episodes: int = 4
    """Episodes per listed variant."""
    steps: int = 1000
    """Control steps per episode (0.02 s each); an episode ends early only when the env terminates it."""
    seed: int = 0
    """Global seed; episode k of a variant always gets the same seed (see README), whatever --workers."""
    workers: int = 1
    """Worker processes recording episodes, one physics client each, while this process writes; 0
    records in this process (no parallelism, for debugging)."""
    backend: Literal["process", "ray"] = "process"
    """Where episodes are recorded: "process", --workers spawned processes on this machine; "ray", Ray tasks
    on a cluster (`pip install 'linetracer[ray]'`), at most 2 x --workers in flight. The arrays are the
    same either way."""
    ray_address: str | None = None
    """With --backend ray: the cluster to join ("auto", or host:port); by default a local Ray instance with
    --workers CPUs is started and stopped."""
    commit_interval_s: float = 1.0
    """Finished episodes are committed together at most this often (or once they hold 16384 frames): a
    commit costs the writer tens of ms whatever its size. A crash loses at most this much finished work
    (a rerun records it again); 0 commits every episode as soon as it is in order."""
    start: Literal["default", "random"] = "default"
    """Where the car starts: the track's start pose, or a random pose on the line."""
    track_seed: int | None = None
    """Track seed of the `random`, `procedural` and `cue_delay` variants; by default each of their episodes
    draws its own."""
    family: FamilyConfig = FamilyConfig()
    """The line family the `procedural` variant draws its tracks from (robot.FamilyConfig): each range
    (lo, hi) is drawn uniformly per track, lo == hi fixes it, a probability 0 turns its feature off. Only
    with a `procedural` variant."""
    cue: CueDelayConfig = CueDelayConfig()
    """The `cue_delay` variant's pairs and marks (robot.CueDelayConfig), e.g. `--cue.delays-steps 10 25` for drives
    whose longest cue-to-probe delay is 25 steps. Only with a cue_delay variant."""
    explore: bool = True
    """Exploration noise of the controller (speed/gain draws, OU perturbation); off gives plain following."""
    lost_line_timeout_s: float = 1.0
    """An episode ends once the line has been out of sight this long."""
    append: bool = False
    """Add episodes of a different config (or more episodes of the same one) to an existing dataset."""
    overwrite: bool = False
    """Replace an existing dataset at --out."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        if not str(self.out).strip():
            raise ValueError(f"CollectConfig.out must be a path, got {self.out!r}")
        specs = self.variants if isinstance(self.variants, (tuple, list)) else str(self.variants).split(",")
        specs = tuple(n.strip() for n in specs if n.strip())
        if not specs:
            raise ValueError(f"CollectConfig.variants must list at least one variant, got {self.variants!r}")
        names, track_files = [], {}
        for spec in specs:
            if is_track_file(spec):
                name = variant_name(spec)
                if name in TRACK_NAMES:
                    raise ValueError(f"CollectConfig.variants: {spec} would record as variant {name!r}, the name of "
                                     "a built-in track; rename the file")
                if name in track_files:
                    raise ValueError(f"CollectConfig.variants: two track files named {name!r} (a .json variant is "
                                     "named by its file stem); rename one")
                try:
                    track_files[name] = read_track_file(spec)
                except ValueError as err:
                    raise ValueError(f"CollectConfig.variants: {err}") from None
            elif spec not in TRACK_NAMES:
                raise ValueError(f"CollectConfig.variants: unknown variant {spec!r} (known: {', '.join(TRACK_NAMES)}, "
                                 "or a .json track file)")
            else:
                name = spec
            names.append(name)
        if len(set(names)) != len(names):
            raise ValueError(f"CollectConfig.variants lists a variant twice: {','.join(specs)}")
        object.__setattr__(self, "variants", ",".join(specs))
        object.__setattr__(self, "_names", tuple(names))
        # The JSON of each .json variant, read once here: the dataset config carries it from now on.
        object.__setattr__(self, "_track_files", track_files)
        for name, low in (("episodes", 1), ("steps", 1), ("seed", 0), ("workers", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"CollectConfig.{name} must be an integer >= {low}, got {value!r}")
        if self.workers > MAX_WORKERS:
            raise ValueError(f"CollectConfig.workers must be <= {MAX_WORKERS}, got {self.workers}")
        if not (math.isfinite(self.commit_interval_s) and self.commit_interval_s >= 0):
            raise ValueError(f"CollectConfig.commit_interval_s must be >= 0, got {self.commit_interval_s}")
        if self.backend not in BACKENDS:
            raise ValueError(f"CollectConfig.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend == "ray" and self.workers < 1:
            raise ValueError("CollectConfig.workers must be >= 1 with backend 'ray' (the tasks in flight), got 0")
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError("CollectConfig.ray_address needs backend 'ray'")
        if self.start not in ("default", "random"):
            raise ValueError(f"CollectConfig.start must be 'default' or 'random', got {self.start!r}")
        if not isinstance(self.family, FamilyConfig):
            raise ValueError(f"CollectConfig.family must be a robot.FamilyConfig, got {self.family!r}")
        if self.family != FamilyConfig() and "procedural" not in names:
            raise ValueError("CollectConfig.family is set but --variants lists no procedural variant to draw from it")
        if not isinstance(self.cue, CueDelayConfig):
            raise ValueError(f"CollectConfig.cue must be a robot.CueDelayConfig, got {self.cue!r}")
        if self.cue != CueDelayConfig() and TWIN_VARIANT not in names:
            raise ValueError("CollectConfig.cue is set but --variants lists no cue_delay variant to lay it out")
        if self.track_seed is not None and (not isinstance(self.track_seed, int) or self.track_seed < 0):
            raise ValueError(f"CollectConfig.track_seed must be an integer >= 0, got {self.track_seed!r}")
        if not (math.isfinite(self.lost_line_timeout_s) and self.lost_line_timeout_s > 0):
            raise ValueError(f"CollectConfig.lost_line_timeout_s must be positive, got {self.lost_line_timeout_s}")
        if self.append and self.overwrite:
            raise ValueError("CollectConfig.append and CollectConfig.overwrite exclude each other, got both")

    @property
    def variant_names(self) -> tuple[str, ...]:
        """The variants as recorded: built-in names, and the file stem of each .json variant."""
        return self._names

    @property
    def track_files(self) -> dict[str, dict]:
        """The JSON object of each .json variant's file, by variant name (read when the config was made)."""
        return json.loads(json.dumps(self._track_files))

    def controller_config(self) -> ControllerConfig:
        return controller_config(self.explore)

    def sim_config(self) -> SimConfig:
        return SimConfig()

    def dataset_config(self) -> dict:
        """What makes a dataset this one (JSON-ready): the flags that change the data, and the controller
        and simulator settings they imply. Stored with every collection run."""
        fields = {k: v for k, v in asdict(self).items() if k not in _RUNTIME_FIELDS}
        fields["variants"] = list(self.variant_names)
        # Only where used, so a config without .json variants stays what it was before they existed
        # (and so does its datasets' fingerprint).
        if self._track_files:
            fields["track_files"] = self.track_files
        if "procedural" in self.variant_names:
            fields["family"] = self.family.to_dict()
        else:
            del fields["family"]
        if TWIN_VARIANT in self.variant_names:
            # Its pairs' layout (--cue) and the controller it is driven with (robot.cue), which no flag changes.
            fields["cue"] = self.cue.to_dict()
            fields["cue_controller"] = asdict(cue_controller_config(self.explore))
        else:
            del fields["cue"]
        return _jsonable({
            **fields,
            "controller": asdict(self.controller_config()),
            "sim": asdict(self.sim_config()),
        })

    @property
    def total_episodes(self) -> int:
        return self.episodes * len(self.variant_names)


def cue_config(stored: dict) -> CueDelayConfig:
    """The `CueDelayConfig` of a dataset config's "cue" entry (JSON lists back to tuples)."""
    return CueDelayConfig.from_dict(stored)


def family_config(stored: dict) -> FamilyConfig:
    """The `FamilyConfig` of a dataset config's "family" entry (JSON lists back to tuples)."""
    return FamilyConfig.from_dict(stored)


def _jsonable(value):
    """Tuples to lists, recursively, so a config compares equal to its JSON round trip."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def config_differences(stored: dict, requested: dict, prefix: str = "") -> list[str]:
    """Human-readable differences between two `dataset_config()` dicts, e.g.
    "steps: 1000 in the dataset, 500 requested"; nested fields as "controller.gain"."""

    def order(key: str) -> tuple[bool, str]:
        # Plain fields first: "explore: True ... False" says more than the controller fields it implies.
        return isinstance(stored.get(key), dict) or isinstance(requested.get(key), dict), key

    out = []
    for key in sorted(set(stored) | set(requested), key=order):
        name = f"{prefix}{key}"
        if key not in stored:
            out.append(f"{name}: absent in the dataset, {_short(requested[key])} requested")
        elif key not in requested:
            out.append(f"{name}: {_short(stored[key])} in the dataset, absent from this version")
        elif isinstance(stored[key], dict) and isinstance(requested[key], dict):
            out.extend(config_differences(stored[key], requested[key], f"{name}."))
        elif stored[key] != requested[key]:
            out.append(f"{name}: {_short(stored[key])} in the dataset, {_short(requested[key])} requested")
    return out


def _short(value, limit: int = 60) -> str:
    """repr of a config value, cut to `limit` characters (a track file's points would fill a screen)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --- the plan --------------------------------------------------------------------------------------
NO_TRACK_SEED = -1
_VERSIONED = ("linetracer", "numpy", "zarr", "pybullet", "gymnasium")


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to record one episode."""

    episode_index: int  # position in the dataset
    run: int
    variant: str
    variant_episode: int  # this variant's episode number over the whole dataset (k)
    seed: int  # episode seed: resets the env
    controller_seed: int
    track_seed: int  # procedural track seed, NO_TRACK_SEED for fixed tracks
    steps: int
    start: str
    explore: bool
    lost_line_timeout_s: float
    # A .json variant's track: its stored JSON object as canonical text (hashable, so it keys the
    # worker's env); "" for the built-in tracks.
    track_file: str = ""
    # The line family of a procedural episode (robot.FamilyConfig); None for the other tracks.
    family: FamilyConfig | None = None
    # The pairs of a cue_delay episode (robot.CueDelayConfig); None for the other tracks.
    cue: CueDelayConfig | None = None


def episode_seed(seed: int, variant: str, k: int) -> int:
    """Seed of variant `variant`'s `k`-th episode under global `seed` (a uint32)."""
    state = np.random.SeedSequence([seed, zlib.crc32(variant.encode()), k]).generate_state(1, np.uint32)
    return int(state[0])


def _child_seeds(seed: int) -> tuple[int, int]:
    controller, track = np.random.SeedSequence(seed).generate_state(2, np.uint32)
    return int(controller), int(track)


def plan_episodes(runs: list[dict]) -> list[EpisodeTask]:
    """Every episode the runs call for, in commit order."""
    tasks: list[EpisodeTask] = []
    seen: dict[str, int] = {}
    for r, run in enumerate(runs):
        cfg = run["config"]
        track_files = {name: json.dumps(data, sort_keys=True) for name, data in cfg.get("track_files", {}).items()}
        family = family_config(cfg["family"]) if "family" in cfg else None
        cue = cue_config(cfg["cue"]) if "cue" in cfg else None
        for i in range(cfg["episodes"]):
            for variant in cfg["variants"]:
                k = seen.get(variant, 0)
                seen[variant] = k + 1
                seed = episode_seed(cfg["seed"], variant, k)
                controller_seed, drawn_track_seed = _child_seeds(seed)
                if variant in SEEDED_TRACK_NAMES:
                    track_seed = drawn_track_seed if cfg["track_seed"] is None else cfg["track_seed"]
                else:
                    track_seed = NO_TRACK_SEED
                tasks.append(EpisodeTask(
                    episode_index=len(tasks), run=r, variant=variant, variant_episode=k, seed=seed,
                    controller_seed=controller_seed, track_seed=track_seed, steps=cfg["steps"],
                    start=cfg["start"], explore=cfg["explore"], lost_line_timeout_s=cfg["lost_line_timeout_s"],
                    track_file=track_files.get(variant, ""), family=family if variant == "procedural" else None,
                    cue=cue if variant == TWIN_VARIANT else None,
                ))
    return tasks


def new_run(cfg: CollectConfig) -> dict:
    """The record of one collection run kept in the store's root attrs."""
    versions = {}
    for name in _VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "config": cfg.dataset_config(),
        "invocation": asdict(cfg),  # every flag of the command that started it
        "num_episodes": cfg.total_episodes,
        "versions": versions,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def _check_track_files(path: str | Path, runs: list[dict], requested: dict) -> None:
    """A .json variant already in the dataset must have the same track: its name would otherwise stand
    for two tracks (neither resuming nor appending may change it)."""
    for name, data in requested.get("track_files", {}).items():
        for run in runs:
            stored = run["config"].get("track_files", {}).get(name)
            if stored is not None and stored != data:
                raise DatasetError(
                    f"{path}: the track file of variant {name!r} changed since the dataset recorded it; restore "
                    "it (Dataset.track_file has the recorded copy), rename it to record a new variant, or pass "
                    "--overwrite"
                )


def planned(runs: list[dict]) -> int:
    return sum(run["num_episodes"] for run in runs)


def reconcile(path: str | Path, runs: list[dict], committed: int, cfg: CollectConfig) -> list[dict]:
    """The runs after this command: unchanged (resume, or nothing to do), the last one grown, or one
    more run (`--append`). A different config without --append is a DatasetError naming what differs."""
    requested = cfg.dataset_config()
    _check_track_files(path, runs, requested)
    matching = [r for r, run in enumerate(runs) if run["config"] == requested]
    if matching:
        if matching[-1] != len(runs) - 1 and committed < planned(runs):
            raise DatasetError(
                f"{path}: its last collection, of another config, is incomplete ({committed} of "
                f"{planned(runs)} episodes); re-run that command to finish it"
            )
        return runs
    last = runs[-1]
    stored = last["config"]
    recipe = {k: v for k, v in requested.items() if k != "episodes"}
    same_recipe = recipe == {k: v for k, v in stored.items() if k != "episodes"}
    if same_recipe and cfg.episodes > stored["episodes"]:
        if not cfg.append:
            raise DatasetError(
                f"{path}: holds {stored['episodes']} episodes per variant of this config, {cfg.episodes} "
                "requested; pass --append to grow it (or --overwrite to replace it)"
            )
        grown = {**last, "config": requested, "num_episodes": cfg.total_episodes}
        return [*runs[:-1], grown]
    if cfg.append:
        if committed < planned(runs):
            raise DatasetError(
                f"{path}: its last collection is incomplete ({committed} of {planned(runs)} episodes); "
                "re-run that command to finish it before appending"
            )
        return [*runs, new_run(cfg)]
    # Name the differences from the run this command comes closest to.
    diffs = min((config_differences(run["config"], requested) for run in runs), key=len)
    shown = "; ".join(diffs[:3]) + (f"; and {len(diffs) - 3} more" if len(diffs) > 3 else "")
    raise DatasetError(
        f"{path}: holds a dataset of another config ({shown}); pass --append to add these episodes "
        "or --overwrite to replace it"
    )


# --- the tracks of a collection ------------------------------------------------------------------
# The tracks of a collection: `.json` variants, read once when the config is made and kept in the
# dataset config, and what an episode's track draws (`track_facts`, stored per episode under `meta/`).
# 
# A `.json` variant is named by its file's stem; the file's JSON object (the layout of
# `robot.Track.to_dict`) is stored in the run's config under "track_files", so a dataset describes its
# own tracks, the workers build them from that copy, and a file edited since makes the config differ.


def variant_name(spec: str) -> str:
    """The variant a track file records as: its file name without the extension."""
    return Path(spec).stem


def read_track_file(spec: str) -> dict:
    """The JSON object of a track file, checked by building the track from it; any problem is a
    one-line `ValueError` naming the file."""
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"{spec}: track file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{spec}: unreadable track file ({type(err).__name__}: {err})") from None
    try:
        # NaN would never compare equal to itself, and a stored config must equal its own re-read.
        data = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as err:
        raise ValueError(f"{spec}: not valid JSON ({err})") from None
    try:
        Track.from_dict(data, source=spec)  # its errors start with the file's name
    except TrackError as err:
        raise ValueError(" ".join(str(err).split())) from None
    return data


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def track_facts(track: Track) -> dict[str, float | int]:
    """What `track` draws, by `keys.TRACK_FACT_SPECS` key: the main line's width, dashes (0, 0 when
    solid) and tightest turn (as `robot.family` draws it: a passing loop's own ramps, 0.41 m or wider,
    are not counted), and the forks and crossings among its junctions."""
    main = track.line(track.main_line)
    on, off = main.dash_m if main.dash_m else (0.0, 0.0)
    kinds = [j.kind for j in track.junctions]
    return {
        keys.LINE_WIDTH: float(main.width_m),
        keys.DASH_ON: float(on),
        keys.DASH_OFF: float(off),
        keys.MIN_RADIUS: _min_radius_m(main.vertices_m, main.closed),
        keys.FORKS: kinds.count("fork"),
        keys.CROSSINGS: kinds.count("cross"),
    }


def _min_radius_m(vertices_m: np.ndarray, closed: bool) -> float:
    """Smallest circumradius of three consecutive vertices (a circle's radius wherever it is sampled,
    however unevenly; infinite along a straight). `vertices_m` (K, 2), closed lines repeat the first."""
    v = vertices_m
    keep = np.r_[True, np.linalg.norm(np.diff(v, axis=0), axis=1) > 1e-9]
    v = v[keep]
    if closed and len(v) > 2:
        v = np.vstack([v[-2:-1], v])  # the vertex before the first, so the seam counts too
    if len(v) < 3:
        return math.inf
    a, b, c = v[:-2], v[1:-1], v[2:]  # (K-2, 2) each
    ab, bc, ca = (np.linalg.norm(x, axis=1) for x in (b - a, c - b, a - c))
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])  # twice the area
    with np.errstate(divide="ignore"):
        radius = ab * bc * ca / (2 * cross)
    return float(radius.min())
