"""The collection plan: which episode sits at which index, with which seeds, and how a command's config
is reconciled with a dataset already at --out (resume, extend, append, or refuse).

Order: a collection run of E episodes per variant over variants (v_0..v_{V-1}) commits episode
i * V + j as variant v_j's i-th episode of that run (interleaved), so a partial dataset stays balanced
and growing --episodes only appends. The store's plan is its runs' plans one after another.

Seeds: variant v's k-th episode in the whole dataset gets the episode seed
`SeedSequence([seed, crc32(v), k]).generate_state(1)[0]`; it depends on nothing else (not the worker
that records it, not the other variants listed). The env is reset with it, and the controller seed and
the track seed of a `random` or `procedural` episode are drawn from `SeedSequence(episode seed)`.
"""

from __future__ import annotations

import datetime
import json
import zlib
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from collect.config import CollectConfig, config_differences, family_config
from collect.errors import DatasetError
from robot import SEEDED_TRACK_NAMES, FamilyConfig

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
