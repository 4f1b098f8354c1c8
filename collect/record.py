"""Recording one episode: drive `envs.LineTracerEnv` with its `ControllerPolicy` for a task's steps,
into an `EpisodeRecord` (the episode in memory, what a worker sends back and the writer appends).

This is what runs in the worker processes, so it imports the env and numpy, never zarr. Each process
keeps one env per (variant, settings): an env builds its track's raster and index once, and switching
an env between tracks would rebuild them every episode.
"""

from __future__ import annotations

import json
import logging
import signal
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from collect import keys
from collect.config import NO_TRACK_SEED, EpisodeTask, track_facts
from collect.twins import TWIN_VARIANT, cue_side_mask, drive_twins
from envs import ControllerPolicy, LineTracerEnv, run_episode
from commandline import interrupts_held
from robot import BRANCHES, controller_config
from robot.cue import cue_controller_config

log = logging.getLogger(__name__)

# Keys a recorder fills; the writer adds data/episode_index and data/frame_index itself.
RECORDED_KEYS = tuple(k for k in keys.DATA_SPECS if k not in (keys.EPISODE_INDEX, keys.FRAME_INDEX))


@dataclass
class EpisodeRecord:
    """Arrays of one episode, (T, ...) each, plus the episode's facts.

    `data[LABEL_LINE]` indexes `line_names` and `data[LABEL_JUNCTION]` indexes `junction_names`
    (-1: no junction), both the episode's own track's names; the writer maps them to the dataset's
    vocabularies. `data[LABEL_BRANCH_CHOICE]` indexes `robot.BRANCHES`. A cue-delay drive's `data` also
    holds its twin arrays (`keys.TWIN_DATA_SPECS`, `collect.twins.drive_twins`), all of them or none.
    """

    variant: str
    track: str
    seed: int
    track_seed: int
    data: dict[str, np.ndarray]
    line_names: tuple[str, ...]
    junction_names: tuple[str, ...] = ()
    laps: int = 0
    lap_completed: bool = False
    line_losses: int = 0
    # Position in the collection plan; the writer checks it against the next index to commit.
    episode_index: int = -1
    run: int = 0
    # What the episode's track draws, by `keys.TRACK_FACT_SPECS` key (see `collect.config.track_facts`);
    # a key left out is stored as unknown (`keys.TRACK_FACT_UNKNOWN`).
    track_facts: dict[str, float | int] = field(default_factory=dict)
    # Its track's cue sides (`keys.CUE_SIDES`, `collect.twins.cue_side_mask`); NO_CUE_SIDES without pairs.
    cue_sides: int = keys.NO_CUE_SIDES
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.data[keys.IMAGE]))

    @property
    def has_twins(self) -> bool:
        return keys.IMAGE_TWIN in self.data

    def validate(self) -> None:
        """Raise ValueError unless every recorded array is present with the layout's shape and dtype."""
        n = len(self)
        if n < 1:
            raise ValueError(f"episode {self.episode_index}: has no steps")
        specs = {**keys.DATA_SPECS, **keys.TWIN_DATA_SPECS}
        for key in RECORDED_KEYS + (tuple(keys.TWIN_DATA_SPECS) if self.has_twins else ()):
            if key not in self.data:
                raise ValueError(f"episode {self.episode_index}: missing array {key!r}")
            tail, dtype = specs[key]
            arr = self.data[key]
            if arr.shape != (n, *tail) or arr.dtype != dtype:
                raise ValueError(
                    f"episode {self.episode_index}: {key} is {arr.dtype}{arr.shape}, expected {dtype}{(n, *tail)}"
                )


_BRANCH_INDEX = {name: i for i, name in enumerate(BRANCHES)}
_ENVS: dict[tuple, tuple[LineTracerEnv, ControllerPolicy]] = {}


def _env_key(task: EpisodeTask) -> tuple:
    return task.variant, task.track_file, task.family, task.cue, task.start, task.explore, task.lost_line_timeout_s


def _env_for(task: EpisodeTask) -> tuple[LineTracerEnv, ControllerPolicy]:
    key = _env_key(task)
    if key not in _ENVS:
        settings = dict(start=task.start, lost_line_timeout_s=task.lost_line_timeout_s)
        # The first reset connects the env's physics client. Recording in the command's own process
        # (--workers 0), Ctrl-C there would leave pybullet's client half made, and its finaliser would print
        # a traceback as the command exits: the env is built whole, then the interrupt is raised.
        with interrupts_held():
            if task.track_file:
                env = _json_track_env(task, settings)
            elif task.family is not None:
                env = LineTracerEnv(track=task.variant, family=task.family, **settings)
            elif task.cue is not None:
                env = LineTracerEnv(track=task.variant, cue=task.cue, **settings)
            else:
                env = LineTracerEnv(track=task.variant, **settings)
            env.reset(seed=0, options={"track_seed": task.track_seed} if task.track_seed != NO_TRACK_SEED else None)
        # The cue-delay task is driven with less yaw-rate noise, so the car never strays onto its marks.
        config = cue_controller_config(task.explore) if task.variant == TWIN_VARIANT else controller_config(task.explore)
        _ENVS[key] = env, ControllerPolicy(env, seed=task.controller_seed, config=config)
    return _ENVS[key]


def _json_track_env(task: EpisodeTask, settings: dict) -> LineTracerEnv:
    """The env of a .json variant, built from the JSON stored in the dataset config (never the user's
    file, which may have changed or be on another machine). The env takes a track file, so the JSON is
    written to a private one that the env reads as it is built and that is removed right after."""
    # Named by the variant whatever the JSON says, so meta/track never confuses it with a built-in track.
    data = {**json.loads(task.track_file), "name": task.variant}
    with tempfile.TemporaryDirectory(prefix="linetracer-track-") as tmp:
        path = Path(tmp) / f"{task.variant}.json"
        path.write_text(json.dumps(data))
        return LineTracerEnv(track=path, **settings)


def warm_up(tasks: list[EpisodeTask]) -> None:
    """Build the envs `tasks` will use in this process before the first of them: tracks rasterised,
    physics world built and its start state saved (see `robot.Simulator.reset`), controller tables
    made. A worker runs this as it starts, so its first episode of each variant is as fast as the
    rest. Never raises: an env that fails to build here fails again, with its own message, in the
    episode that needs it."""
    # random, procedural: a track per episode, built at its reset
    for task in {_env_key(t): t for t in tasks if t.track_seed == NO_TRACK_SEED}.values():
        try:
            _env_for(task)  # builds the env and resets it once
        except Exception as err:
            log.debug("warm-up of %s failed (%s); its first episode will build it", task.variant, err)


def start_worker(warm_up: Callable[[list[EpisodeTask]], None] | None, tasks: list[EpisodeTask]) -> None:
    """What a spawned recording worker runs as it starts: it ignores Ctrl-C (SIGINT, which a terminal
    sends to every process of the command), which is the writer's to handle (it commits what it has,
    then ends the workers), and runs `warm_up(tasks)` where given."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if warm_up is not None:
        warm_up(tasks)


def close_envs() -> None:
    """Release this process's physics clients."""
    for env, _ in _ENVS.values():
        env.close()
    _ENVS.clear()


def record_episode(task: EpisodeTask) -> EpisodeRecord:
    """Drive one episode through the one episode loop (`envs.run_episode`): exactly `task.steps` steps unless
    the env terminates it first. A `cue_delay` episode's twin arrays are rendered from its poses afterwards.

    Step k stores what was observed at frame k (the reset's or the previous step's observation and
    info) and the command applied during (k, k+1] (the next step's `info["command"]`).
    """
    env, policy = _env_for(task)
    options = {"track_seed": task.track_seed} if task.track_seed != NO_TRACK_SEED else None
    follower = policy.follower
    columns = {key: [] for key in RECORDED_KEYS}
    # Per step, references and Python scalars appended to lists (the env returns new arrays every step),
    # stacked once at the end: item assignment into preallocated arrays cost ~8 us a step.
    image, sensors, wheel, pose, action, stamp = (columns[k] for k in (
        keys.IMAGE, keys.LINE_SENSORS, keys.WHEEL_VELOCITY, keys.POSE, keys.ACTION, keys.TIMESTAMP))
    line, junction, at_fork, branch, cross, lost = (columns[k] for k in (
        keys.LABEL_LINE, keys.LABEL_JUNCTION, keys.LABEL_AT_FORK, keys.LABEL_BRANCH_CHOICE, keys.LABEL_CROSS_TRACK,
        keys.LABEL_LINE_LOST))
    names: dict = {}  # the episode's track's line and junction indices, filled at its first step

    def record(k: int, obs: dict, info: dict, act: np.ndarray, next_info: dict) -> None:
        if not names:
            names["line"] = {name: i for i, name in enumerate(env.track.line_names())}
            names["junction"] = {j.name: i for i, j in enumerate(env.track.junctions)}
        image.append(obs["image"])
        sensors.append(obs["line_sensors"])
        wheel.append(obs["wheel_velocity"])
        pose.append(info["pose"])
        stamp.append(info["sim_time_s"])
        line.append(names["line"][info["line"]])
        junction.append(names["junction"].get(info["junction"], keys.NO_JUNCTION))
        cross.append(info["cross_track_m"])
        lost.append(info["line_lost_s"] > 0)
        state = follower.state  # after act(): the fork flag and branch choice behind this command
        at_fork.append(state.at_fork)
        branch.append(_BRANCH_INDEX[state.branch])
        action.append(next_info["command"])

    episode = run_episode(env, policy, task.steps, seed=task.seed, options=options, policy_seed=task.controller_seed,
                          on_step=record)
    data = {key: np.asarray(values, dtype=keys.DATA_SPECS[key][1]) for key, values in columns.items()}  # (T, ...)
    sides = keys.NO_CUE_SIDES
    if task.variant == TWIN_VARIANT:
        data.update(drive_twins(env.track, data[keys.POSE], data[keys.IMAGE], env.sim_config))
        sides = cue_side_mask(env.track)
    return EpisodeRecord(
        variant=task.variant, track=env.track.name, seed=task.seed, track_seed=task.track_seed, data=data,
        line_names=env.track.line_names(), junction_names=tuple(j.name for j in env.track.junctions),
        laps=episode.laps, lap_completed=episode.laps >= 1, line_losses=episode.line_losses,
        episode_index=task.episode_index, run=task.run, track_facts=track_facts(env.track), cue_sides=sides,
    )
