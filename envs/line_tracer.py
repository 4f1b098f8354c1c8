"""`LineTracer-v0`: the simulated line-tracer car (`robot.Simulator`) as a Gymnasium environment."""

from __future__ import annotations

import math
import os
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.track_index import TrackIndex
from robot import SEEDED_TRACK_NAMES, ControllerConfig, FamilyConfig, LineFollower, SimConfig, Simulator, Track, resolve_track
from robot.cue import CueDelayConfig
from robot.laps import LapCounter, LostLine
from robot.tracks import check_track_spec

OBS_KEYS = ("image", "line_sensors", "wheel_velocity")
INFO_KEYS = (
    "pose", "sim_time_s", "cross_track_m", "progress_m", "lap_progress_m", "laps", "track", "track_seed",
    "line", "junction", "at_junction", "line_lost_s", "line_lost_steps", "line_losses", "reward_progress",
    "reward_cross_track", "command",
)
RESET_OPTION_KEYS = ("track", "start", "track_seed")
START_MODES = ("default", "random")

# start="random": offsets around the drawn point of the main line, small enough that the camera still
# sees the line and the controller picks it up.
START_LATERAL_NOISE_M = 0.01
START_YAW_NOISE_RAD = 0.1
# On an open main line a random start keeps this much line ahead of the car.
START_END_MARGIN_M = 0.3
RENDER_WIDTH, RENDER_HEIGHT = 320, 240  # the tiny renderer costs ~0.4 us a pixel with the 2 mm floor
RENDER_EXTENT_M = 1.2
# Distinct tracks (name, seed) kept per env: each costs a raster and an index (~0.3 s) to build.
TRACK_CACHE_SIZE = 8


@dataclass(frozen=True, eq=False)
class _TrackEntry:
    """A track with what the env precomputes for it once."""

    track: Track
    seed: int  # -1 where the track has no seed
    line_names: tuple[str, ...]
    index: TrackIndex
    periods_m: tuple[float, ...]  # per line: its length if closed (progress wraps), 0 if open
    arena_m: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max of the painted floor
    laps: LapCounter  # the main line's geometry, and the lap progress of the episode on this track


def _check_track(track: Any) -> str | Path:
    """A built-in track name, or the Path of a .json track file."""
    return check_track_spec(track)


def _check_start(start: Any) -> str | tuple[float, float, float]:
    if isinstance(start, str):
        if start not in START_MODES:
            raise ValueError(f"unknown start {start!r}; valid: {', '.join(START_MODES)}, or an (x_m, y_m, yaw_rad)")
        return start
    try:
        pose = tuple(float(v) for v in start)
    except (TypeError, ValueError):
        raise ValueError(f"start must be one of {START_MODES} or an (x_m, y_m, yaw_rad), got {start!r}") from None
    if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
        raise ValueError(f"start pose must be 3 finite numbers (x_m, y_m, yaw_rad), got {start!r}")
    return pose


def _check_track_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"track_seed must be None or an int >= 0, got {seed!r}")
    return int(seed)


class LineTracerEnv(gym.Env):
    """
    ## Description

    A 16 cm differential-drive line-tracer car on a floor with black lines, simulated in PyBullet
    (`robot.Simulator`, one physics client per env). It sees the floor through an 8x12 binary camera
    looking straight down just ahead of it and three binary line sensors under its nose. The task is to
    drive along the line: the built-in tracks are a 8.5 m stadium (`base`), three variants of it that
    differ in one region (`variant1..3`), the stadium with two passing loops whose forks look the same
    to the camera (`junction`), and a seeded procedural loop (`random`, sometimes dashed). One step is
    one 0.02 s control period (5 physics substeps).

    ## Action Space

    `Box(-1, 1, (2,), float32)`: the left and right wheel velocity commands as fractions of the car's
    wheel limit, `CarSpec.max_wheel_vel_rad_s` (15 rad/s by default, 0.45 m/s at the 3 cm wheel rim);
    +1 drives that wheel forward at full speed. Actions outside [-1, 1] are clipped (the simulator
    clips the wheel command to the limit); `info["command"]` is the command applied, in rad/s. A
    non-finite action raises `ValueError`.

    ## Observation Space

    A `Dict`:

    | Key              | Shape   | Dtype   | Range       | Meaning                                            |
    |------------------|---------|---------|-------------|----------------------------------------------------|
    | `image`          | (8, 12) | uint8   | {0, 1}      | camera frame, 1 = line; row 0 far edge, col 0 left |
    | `line_sensors`   | (3,)    | uint8   | {0, 1}      | left, centre, right sensor over the line           |
    | `wheel_velocity` | (2,)    | float32 | [-15, 15]   | measured left, right wheel velocity, rad/s         |

    The camera footprint is 12 cm wide and 8 cm long, 12-20 cm ahead of the axle (1 cm per pixel).
    The wheel velocity is measured from the joints and clipped to the wheel limit: hard reversals
    overshoot it for a few steps by up to ~20%.

    ## Rewards

    Per step, `reward_progress + reward_cross_track`, both in `info`:
    - `reward_progress = progress_m`, the arc length (m) the car advanced along the line it is
      nearest to (negative when driving backwards); 0 on a step where the nearest line changes.
    - `reward_cross_track = -cross_track_penalty * |cross_track_m| * dt`: the penalty is per metre of
      cross-track error per second, so an episode's sum does not depend on the control rate. With the
      default 5.0, driving 5 cm beside the line costs what following it at 0.25 m/s earns.

    ## Starting State

    `start="default"`: the track's start pose (deterministic). `start="random"`: a point drawn
    uniformly along the main line (the last 0.3 m excluded on an open line), heading along it, offset
    by U(-1, 1) cm sideways and U(-0.1, 0.1) rad in yaw. Or an explicit `(x_m, y_m, yaw_rad)` inside the
    arena. The wheels start at rest. A reset at a new start pose (or on a new track) builds the world and
    saves PyBullet's state once the car has settled; a reset at the same pose restores that state
    (`Simulator.reset`), so episodes never depend on earlier ones: they are bit-identical to episodes in
    a fresh simulator.

    ## Episode End

    Terminated when the line has been lost (no line in the camera and no line sensor firing) for
    longer than `lost_line_timeout_s`, or when the car leaves the arena (the painted floor: the lines'
    bounding box plus 0.6 m). Truncated only by the `TimeLimit` of the registration: 3000 steps (60 s).

    ## Info

    `INFO_KEYS`: `pose` (3,) float64 x_m, y_m, yaw_rad of the axle midpoint; `sim_time_s`;
    `cross_track_m` signed distance to the nearest line (+ = left of its direction); `progress_m` (see
    Rewards); `lap_progress_m`, arc length advanced along the main line since reset, measured at the
    nearest point of the main line (so it keeps counting while the car drives a branch that runs
    beside the main line, and wraps on a closed one); `laps`, completed laps, `floor(lap_progress_m /
    main line length)` and 0 on an open main line; `track` (the track's name) and `track_seed` (-1 for
    tracks without one); `line`, the name of the nearest line, i.e. the branch the car is on (a branch
    still within half a line width of the main line counts as the main line, as in `Track.nearest`);
    `junction` (name or "") and `at_junction`; `line_lost_s`, how long the line has been out of sight;
    `line_lost_steps`, the frames since reset with the line out of sight, and `line_losses`, the runs of them
    (`robot.laps.LostLine`; the reset's frame never counts);
    `reward_progress`, `reward_cross_track`; `command` (2,) float32, the wheel command applied, rad/s.

    ## Arguments

    All keyword-only; `gymnasium.make("LineTracer-v0", track="junction", start="random")`.
    - `track="base"`: a name from `robot.TRACK_NAMES` or the path of a `.json` track file
      (`robot.resolve_track`); anything else raises `ValueError` listing the valid names.
    - `track_seed=None`: the seed of the `random` and `procedural` tracks; None draws one from
      `np_random` at each reset, so every episode gets a new loop. Ignored by the other tracks.
    - `start="default"`: "default", "random" or `(x_m, y_m, yaw_rad)`, see Starting State.
    - `lost_line_timeout_s=1.0`: how long the line may be out of sight before termination (`math.inf`
      never terminates for it).
    - `cross_track_penalty=5.0`: reward per metre of cross-track error per second, see Rewards.
    - `render_mode=None`: "rgb_array" returns a 320x240 top-down view centred on the car, 1.2 m of
      floor across with the line painted; "human" opens the PyBullet GUI (needs a display) and paces
      steps to real time.
    - `sim_config=None`: `robot.SimConfig` (car, sensors, timing); "human" turns its `gui` on.
    - `family=None`: the `robot.FamilyConfig` (or a dict of its fields) the `procedural` track draws from;
      None: its defaults.
    - `cue=None`: the `robot.CueDelayConfig` (or a dict of its fields) the `cue_delay` track lays its marks by;
      None: its defaults.

    `reset(seed=..., options={...})` takes the options `track`, `start` and `track_seed` (valid as the
    arguments above); they replace the arguments from that reset on. Other keys raise `ValueError`.

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        *,
        track: str | os.PathLike = "base",
        track_seed: int | None = None,
        start: str | tuple[float, float, float] = "default",
        lost_line_timeout_s: float = 1.0,
        cross_track_penalty: float = 5.0,
        render_mode: str | None = None,
        sim_config: SimConfig | None = None,
        family: FamilyConfig | dict | None = None,
        cue: CueDelayConfig | dict | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']} or None")
        if not lost_line_timeout_s > 0:
            raise ValueError(f"lost_line_timeout_s must be positive, got {lost_line_timeout_s}")
        if not (math.isfinite(cross_track_penalty) and cross_track_penalty >= 0):
            raise ValueError(f"cross_track_penalty must be a finite number >= 0, got {cross_track_penalty}")
        sim_config = sim_config or SimConfig()
        if render_mode == "human":
            # pybullet ends the whole process when its GUI finds no X server; fail here instead.
            if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
                raise RuntimeError("render_mode='human' opens the PyBullet GUI, which needs a display "
                                   "(DISPLAY is unset); use render_mode='rgb_array' without one")
            sim_config = replace(sim_config, gui=True)
        self.render_mode = render_mode
        self.sim_config = sim_config
        self.lost_line_timeout_s = float(lost_line_timeout_s)
        self.cross_track_penalty = float(cross_track_penalty)
        if isinstance(family, dict):
            family = FamilyConfig.from_dict(family)
        if family is not None and not isinstance(family, FamilyConfig):
            raise ValueError(f"family must be a robot.FamilyConfig, a dict of its fields or None, got {family!r}")
        self.family = family
        if isinstance(cue, dict):
            cue = CueDelayConfig.from_dict(cue)
        if cue is not None and not isinstance(cue, CueDelayConfig):
            raise ValueError(f"cue must be a robot.CueDelayConfig, a dict of its fields or None, got {cue!r}")
        self.cue = cue
        self._track_spec = _check_track(track)
        self._track_seed = _check_track_seed(track_seed)
        self._start = _check_start(start)
        self._tracks: OrderedDict[tuple, _TrackEntry] = OrderedDict()
        if isinstance(self._track_spec, Path):
            self._load_track(self._track_spec, None)  # a bad file fails here, not at the first reset

        cam, car = sim_config.camera, sim_config.car
        self._dt_s = sim_config.control_dt_s
        self._max_wheel = car.max_wheel_vel_rad_s
        if abs(self._dt_s - 0.02) > 1e-12:
            self.metadata = {**self.metadata, "render_fps": round(1 / self._dt_s)}
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 1, shape=(cam.rows, cam.cols), dtype=np.uint8),
            "line_sensors": spaces.Box(0, 1, shape=(len(sim_config.line_sensors.points_car()),), dtype=np.uint8),
            "wheel_velocity": spaces.Box(-self._max_wheel, self._max_wheel, shape=(2,), dtype=np.float32),
        })
        self._lost = LostLine((cam.rows, cam.cols), self.observation_space["line_sensors"].shape[0])
        self.sim: Simulator | None = None  # built at the first reset, once the track is known
        self.track: Track | None = None
        self._entry: _TrackEntry | None = None
        self._frame_due_s = 0.0

    # --- tracks ----------------------------------------------------------------------------------
    def _load_track(self, spec: str | Path, seed: int | None) -> _TrackEntry:
        seeded = spec in SEEDED_TRACK_NAMES
        key = (spec, seed if seeded else None)
        entry = self._tracks.get(key)
        if entry is not None:
            self._tracks.move_to_end(key)
            return entry
        track = resolve_track(spec, seed or 0, family=self.family, cue=self.cue)
        entry = _TrackEntry(
            track=track,
            seed=seed if seeded else -1,
            line_names=track.line_names(),
            index=TrackIndex(track),
            periods_m=tuple(ln.length_m if ln.closed else 0.0 for ln in track.lines),
            arena_m=track.bounds_m(),
            laps=LapCounter(track.line(track.main_line)),
        )
        self._tracks[key] = entry
        if len(self._tracks) > TRACK_CACHE_SIZE:
            self._tracks.popitem(last=False)
        return entry

    def _start_pose(self, entry: _TrackEntry, start: str | tuple) -> tuple[float, float, float] | None:
        """The car's pose for this episode (None: the track's start pose); draws from `np_random`."""
        if start == "default":
            return None
        if start == "random":
            v, cum = entry.laps.vertices_m, entry.laps.cum_m  # (K, 2), (K,)
            main = entry.track.line(entry.track.main_line)
            s_max = cum[-1] if main.closed else max(cum[-1] - START_END_MARGIN_M, 0.0)
            s = self.np_random.uniform(0.0, s_max)
            k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(v) - 2)
            d = v[k + 1] - v[k]
            heading = math.atan2(d[1], d[0])
            lateral = self.np_random.uniform(-START_LATERAL_NOISE_M, START_LATERAL_NOISE_M)
            yaw = heading + self.np_random.uniform(-START_YAW_NOISE_RAD, START_YAW_NOISE_RAD)
            x, y = v[k] + (s - cum[k]) / (cum[k + 1] - cum[k]) * d
            x, y = x - lateral * math.sin(heading), y + lateral * math.cos(heading)
            return float(x), float(y), float(yaw)
        x_min, y_min, x_max, y_max = entry.arena_m
        if not (x_min < start[0] < x_max and y_min < start[1] < y_max):
            raise ValueError(f"start pose {start} is outside the arena of track {entry.track.name!r}: "
                             f"x in ({x_min:.2f}, {x_max:.2f}), y in ({y_min:.2f}, {y_max:.2f})")
        return start

    # --- Gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        spec, start, track_seed = self._track_spec, self._start, self._track_seed
        if options:
            unknown = sorted(set(options) - set(RESET_OPTION_KEYS))
            if unknown:
                raise ValueError(f"unknown reset options {unknown}; valid keys: {', '.join(RESET_OPTION_KEYS)}")
            spec = _check_track(options["track"]) if "track" in options else spec
            start = _check_start(options["start"]) if "start" in options else start
            track_seed = _check_track_seed(options["track_seed"]) if "track_seed" in options else track_seed
        if spec in SEEDED_TRACK_NAMES and track_seed is None:
            seed_used = int(self.np_random.integers(2**31 - 1))
        else:
            seed_used = track_seed
        entry = self._load_track(spec, seed_used)
        pose = self._start_pose(entry, start)
        self._track_spec, self._start, self._track_seed = spec, start, track_seed

        if self.sim is None:
            self.sim = Simulator(entry.track, self.sim_config)
        self.sim.set_track(entry.track, pose)
        self._entry, self.track = entry, entry.track
        o = self.sim.observe()
        x, y, _ = o.pose.tolist()
        self._line, self._s_m, cross_m, main_s_m = entry.index.locate(x, y)
        entry.laps.reset(main_s_m)
        self._lost.reset()
        self._lost_steps = self._losses = 0
        self._frame_due_s = time.perf_counter()
        info = self._get_info(o, x, y, cross_m, 0.0, 0.0, 0.0, np.zeros(2, dtype=np.float32))
        if self.render_mode == "human":
            self.render()
        return self._get_obs(o), info

    def step(self, action):
        sim = self.sim
        if sim is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # Plain floats: numpy's per-call overhead on a (2,) array exceeds the arithmetic many times over.
        if getattr(action, "shape", None) == (2,):
            left, right = action.tolist()
        else:
            left, right = np.asarray(action, dtype=np.float64).reshape(2).tolist()
        if not (math.isfinite(left) and math.isfinite(right)):
            raise ValueError(f"action must be 2 finite numbers, got {action!r}")
        m = self._max_wheel
        applied = sim.step(np.array((left * m, right * m)))  # rad/s, clipped to the limit
        o = sim.observe()
        entry = self._entry
        x, y, _ = o.pose.tolist()
        line, s_m, cross_m, main_s_m = entry.index.locate(x, y)

        progress_m = 0.0
        if line == self._line:
            progress_m = s_m - self._s_m
            period = entry.periods_m[line]
            if period:  # closed line: the short way round across the seam
                progress_m = (progress_m + period / 2) % period - period / 2
        entry.laps.update(x, y, main_s_m)
        self._line, self._s_m = line, s_m
        lost = self._lost.update(o.image, o.line_sensors)
        if lost:
            self._lost_steps += 1
            self._losses += lost == 1  # a run of lost frames starts
        lost_s = lost * self._dt_s
        x_min, y_min, x_max, y_max = entry.arena_m
        terminated = lost_s > self.lost_line_timeout_s + 1e-9 or not (x_min < x < x_max and y_min < y < y_max)

        reward_cross_track = -self.cross_track_penalty * abs(cross_m) * self._dt_s
        info = self._get_info(o, x, y, cross_m, progress_m, lost_s, reward_cross_track, applied.astype(np.float32))
        if self.render_mode == "human":
            self.render()
        return self._get_obs(o), progress_m + reward_cross_track, terminated, False, info

    def _get_obs(self, o) -> dict[str, np.ndarray]:
        wheel = o.wheel_vel_rad_s.astype(np.float32)  # (2,)
        left, right = o.wheel_vel_rad_s.tolist()
        m = self._max_wheel
        if not (-m <= left <= m and -m <= right <= m):  # rare; np.clip costs more than the rest here
            np.clip(wheel, -m, m, out=wheel)
        return {"image": o.image, "line_sensors": o.line_sensors, "wheel_velocity": wheel}

    def _get_info(self, o, x: float, y: float, cross_m: float, progress_m: float, lost_s: float,
                  reward_cross_track: float, command: np.ndarray) -> dict[str, Any]:
        entry = self._entry
        track = entry.track
        junction = track.junction_at((x, y)) if track.junctions else ""
        return {
            "pose": o.pose,
            "sim_time_s": o.time_s,
            "cross_track_m": cross_m,
            "progress_m": progress_m,
            "lap_progress_m": entry.laps.progress_m,
            "laps": entry.laps.laps,
            "track": track.name,
            "track_seed": entry.seed,
            "line": entry.line_names[self._line],
            "junction": junction,
            "at_junction": junction != "",
            "line_lost_s": lost_s,
            "line_lost_steps": self._lost_steps,
            "line_losses": self._losses,
            "reward_progress": progress_m,
            "reward_cross_track": reward_cross_track,
            "command": command,
        }

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: pass render_mode='rgb_array' or 'human' to the env")
            return None
        if self.sim is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self.render_mode == "rgb_array":
            return self.sim.render_topdown(RENDER_WIDTH, RENDER_HEIGHT, RENDER_EXTENT_M)  # (H, W, 3) uint8
        x, y, yaw = self.sim.pose().tolist()
        self.sim.client.resetDebugVisualizerCamera(
            cameraDistance=0.8, cameraYaw=math.degrees(yaw) - 90, cameraPitch=-55, cameraTargetPosition=[x, y, 0],
        )
        wait_s = self._frame_due_s - time.perf_counter()
        if wait_s > 0:
            time.sleep(wait_s)
        self._frame_due_s = max(self._frame_due_s, time.perf_counter() - self._dt_s) + self._dt_s
        return None

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None


class ControllerPolicy:
    """Scripted driving: `robot.LineFollower` with the env's car and camera, and `config` (default: the
    controller's defaults at the env's control period).

    `policy(obs)` returns the action (normalised wheel commands, clipped to [-1, 1]) for an observation
    of a single env; `policy.follower.state` holds the controller's branch choice and fork flag.
    """

    def __init__(self, env: gym.Env, seed: int | None = 0, config: ControllerConfig | None = None) -> None:
        cfg = env.unwrapped.sim_config
        config = config or ControllerConfig(control_dt_s=cfg.control_dt_s)
        if abs(config.control_dt_s - cfg.control_dt_s) > 1e-12:
            raise ValueError(f"ControllerPolicy: config.control_dt_s {config.control_dt_s} differs from the env's "
                             f"control period {cfg.control_dt_s}")
        self.follower = LineFollower(config, cfg.car, cfg.camera, seed)
        self._scale = 1.0 / cfg.car.max_wheel_vel_rad_s

    def reset(self, seed: int | None = None) -> None:
        """New episode for the controller: new speed and gain draws, from `seed`."""
        self.follower.reset(seed)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        left, right = self.follower.act(obs["image"], obs["line_sensors"]).tolist()  # rad/s
        left, right = left * self._scale, right * self._scale
        if not (-1.0 <= left <= 1.0 and -1.0 <= right <= 1.0):
            left, right = min(max(left, -1.0), 1.0), min(max(right, -1.0), 1.0)
        return np.array((left, right), dtype=np.float32)  # (2,)
