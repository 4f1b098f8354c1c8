"""The one episode loop: a policy drives `LineTracer-v0` for at most `steps` steps. The recorder
(`collect.record`), `linetracer-sim` (`envs.drive`) and the closed loop with the model online (`live.loop`)
all run it; what each adds rides on two hooks:

    obs, info = env.reset(seed, options); policy.reset(policy_seed)
    for k in 0..steps-1:                       # frame i_k is `obs`, its facts `info`
        seen = sees(k, obs, info)              # what the policy sees (default: obs; live: a delayed frame)
        action = policy(seen)
        next_obs, ..., next_info = env.step(action)    # next_info["command"] is u_k, as applied
        on_step(k, obs, info, action, next_info)       # record, measure, feed the predictors
        stop if terminated, truncated, or `laps` laps completed

What an episode counts (`Episode`): line losses, lost steps and the cross-track error over the frames the
policy acted on (i_0 .. i_{T-1}: the frames a dataset stores, so a dataset's meta/line_losses is the runs of
its data/label.line_lost), from the env's info of each frame (`robot.laps` defines them once); laps and lap
progress where the car is at the end (the info after the last step).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

Observation = dict[str, np.ndarray]
Policy = Callable[[Observation], np.ndarray]


@dataclass
class Episode:
    """What one run of `run_episode` did (the cross-track sums start at zero)."""

    steps: int = 0
    """Steps taken: actions applied, frames acted on."""
    terminated: bool = False
    """The env ended the episode (line out of sight too long, or off the arena)."""
    truncated: bool = False
    laps: int = 0
    """Completed laps at the end (the env's info["laps"])."""
    lap_progress_m: float = 0.0
    """Arc length advanced along the main line at the end (info["lap_progress_m"])."""
    lap_length_m: float = 0.0
    """The main line's length if it is closed (a lap), else 0."""
    line_losses: int = 0
    """Runs of frames acted on with the line out of sight (info["line_losses"])."""
    line_lost_steps: int = 0
    """Frames acted on with the line out of sight (info["line_lost_steps"])."""
    cross_track_sum_m: float = 0.0
    cross_track_sq_sum_m2: float = 0.0
    cross_track_max_m: float = 0.0
    sim_time_s: float = 0.0
    """Simulated time at the end."""
    wall_s: float = 0.0
    cpu_s: float = 0.0
    """CPU time of the process over the loop (all its threads): on a shared machine, the time the loop would
    take on a core of its own."""
    last_info: dict = field(default_factory=dict)
    """The env's info after the last step."""

    @property
    def laps_driven(self) -> float:
        return self.lap_progress_m / self.lap_length_m if self.lap_length_m > 0 else math.nan

    @property
    def cross_track_mean_m(self) -> float:
        return self.cross_track_sum_m / self.steps if self.steps else math.nan

    @property
    def cross_track_rms_m(self) -> float:
        return math.sqrt(self.cross_track_sq_sum_m2 / self.steps) if self.steps else math.nan


def lap_length_m(env: gym.Env) -> float:
    """Length of the track's main line if it is closed (a lap), else 0."""
    track = env.unwrapped.track
    main = track.line(track.main_line)
    return main.length_m if main.closed else 0.0


def run_episode(
    env: gym.Env,
    policy: Policy,
    steps: int,
    *,
    seed: int | None = None,
    options: dict | None = None,
    policy_seed: int | None = None,
    laps: int = 0,
    realtime: bool = False,
    sees: Callable[[int, Observation, dict], Observation] | None = None,
    on_step: Callable[[int, Observation, dict, np.ndarray, dict], None] | None = None,
) -> Episode:
    """Reset `env` (`seed`, `options`) and the policy (its `reset(policy_seed)`, if it has one; `policy_seed`
    defaults to `seed`), then drive as the module docstring says: at most `steps` steps, until the env ends
    the episode or (`laps` > 0) that many laps are completed; `realtime` paces the steps at the control period."""
    if steps < 1:
        raise ValueError(f"run_episode: steps must be >= 1, got {steps}")
    obs, info = env.reset(seed=seed, options=options)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset(seed if policy_seed is None else policy_seed)
    dt_s = env.unwrapped.sim_config.control_dt_s
    episode = Episode(lap_length_m=lap_length_m(env))
    acted = info
    cross_sum = cross_sq = cross_max = 0.0
    t_start, cpu_start = time.perf_counter(), time.process_time()
    for k in range(steps):
        action = policy(obs if sees is None else sees(k, obs, info))
        next_obs, _, terminated, truncated, next_info = env.step(action)
        if on_step is not None:
            on_step(k, obs, info, action, next_info)
        cross = abs(info["cross_track_m"])
        cross_sum += cross
        cross_sq += cross * cross
        if cross > cross_max:
            cross_max = cross
        acted = info
        obs, info = next_obs, next_info
        episode.steps = k + 1
        if realtime:
            wait_s = t_start + (k + 1) * dt_s - time.perf_counter()
            if wait_s > 0:
                time.sleep(wait_s)
        if terminated or truncated:
            episode.terminated, episode.truncated = bool(terminated), bool(truncated)
            break
        if laps and info["laps"] >= laps:
            break
    episode.wall_s = time.perf_counter() - t_start
    episode.cpu_s = time.process_time() - cpu_start
    episode.cross_track_sum_m, episode.cross_track_sq_sum_m2, episode.cross_track_max_m = cross_sum, cross_sq, cross_max
    episode.line_losses, episode.line_lost_steps = int(acted["line_losses"]), int(acted["line_lost_steps"])
    episode.laps, episode.lap_progress_m = int(info["laps"]), float(info["lap_progress_m"])
    episode.sim_time_s = float(info["sim_time_s"])
    episode.last_info = info
    return episode
