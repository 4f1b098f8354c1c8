"""`linetracer-bench env`: steps/s of `LineTracer-v0` against the raw control step it wraps.

The raw control step is what any driver of the simulator pays: `Simulator.step` + `Simulator.observe` +
`LineFollower.act`. The env rows run the same controller through `gymnasium.make` (passive checker,
OrderEnforcing, TimeLimit) and through `.unwrapped`; the overhead is the env layer's extra time per
step over the raw one. Variants are interleaved run by run so that load on the machine hits all of them
alike; the overhead is taken from each variant's fastest run (the least disturbed, as `timeit` does),
the medians are shown beside it. Times are this process's CPU time (`time.process_time`; pybullet's
DIRECT client computes in the calling thread), so other processes sharing the cores do not count
toward either side. Also timed: the nearest-line lookup, `Track.locate` against
the env's `TrackIndex`, on the poses of the raw run.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import gymnasium as gym
from commandline import run_command

import envs
from envs import ControllerPolicy
from envs.track_index import TrackIndex
from robot import LineFollower, Simulator, make_track


@dataclass(frozen=True)
class EnvBenchConfig:
    """What to drive and how long."""

    track: str = "base"
    """Built-in track (robot.TRACK_NAMES)."""
    steps: int = 500
    """Control steps per timed run, each from a fresh reset; below the 3000-step TimeLimit."""
    repeats: int = 20
    """Timed runs per variant (after one untimed warm-up), interleaved."""
    seed: int = 0
    """Controller and env seed; the same in every run."""

    def __post_init__(self) -> None:
        if not 0 < self.steps < envs.MAX_EPISODE_STEPS:
            raise ValueError(f"EnvBenchConfig.steps must be in (0, {envs.MAX_EPISODE_STEPS}), got {self.steps}")
        if self.repeats < 1:
            raise ValueError(f"EnvBenchConfig.repeats must be >= 1, got {self.repeats}")


def _time_raw(sim: Simulator, follower: LineFollower, cfg: EnvBenchConfig, poses: list | None = None) -> float:
    sim.reset()
    follower.reset(cfg.seed)
    o = sim.observe()
    start = time.process_time()
    for _ in range(cfg.steps):
        sim.step(follower.act(o.image, o.line_sensors))
        o = sim.observe()
        if poses is not None:
            poses.append(o.pose)
    return (time.process_time() - start) / cfg.steps


def _time_env(env: gym.Env, policy: ControllerPolicy, cfg: EnvBenchConfig) -> float:
    obs, _ = env.reset(seed=cfg.seed)
    policy.reset(cfg.seed)
    start = time.process_time()
    for _ in range(cfg.steps):
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        if terminated or truncated:
            raise RuntimeError(f"the controller's episode on {cfg.track!r} ended early; the timing is invalid")
    return (time.process_time() - start) / cfg.steps


def _time_lookups(track, poses: list) -> tuple[float, float, float]:
    index = TrackIndex(track)
    points = [(float(p[0]), float(p[1])) for p in poses]
    start = time.process_time()
    for xy in points:
        track.locate(xy)
    full = (time.process_time() - start) / len(points)
    passes = []
    for _ in range(2):  # the first pass files the cells it visits (TrackIndex builds them lazily)
        start = time.process_time()
        for x, y in points:
            index.locate(x, y)
        passes.append((time.process_time() - start) / len(points))
    return full, *passes


def run(cfg: EnvBenchConfig) -> list[tuple[str, float, float]]:
    """(row name, fastest, median seconds per step) for raw, gymnasium.make and unwrapped, then the
    two lookups (per call, one pass)."""
    track = make_track(cfg.track, cfg.seed)
    made = gym.make(envs.ENV_ID, track=cfg.track, track_seed=cfg.seed)
    policy = ControllerPolicy(made, seed=cfg.seed)
    made.reset(seed=cfg.seed)  # builds the env's own Simulator before any timing
    raw_sim = Simulator(track, made.unwrapped.sim_config)
    follower = LineFollower(policy.follower.config, raw_sim.config.car, raw_sim.config.camera, cfg.seed)
    times: dict[str, list[float]] = {"raw": [], "make": [], "unwrapped": []}
    poses: list = []
    try:
        _time_raw(raw_sim, follower, cfg)  # warm-up
        _time_env(made, policy, cfg)
        variants = [("raw", lambda: _time_raw(raw_sim, follower, cfg)),
                    ("make", lambda: _time_env(made, policy, cfg)),
                    ("unwrapped", lambda: _time_env(made.unwrapped, policy, cfg))]
        for r in range(cfg.repeats):
            for name, timed in variants[r % 3:] + variants[: r % 3]:  # rotated: no variant always goes first
                times[name].append(timed())
        _time_raw(raw_sim, follower, cfg, poses)
    finally:
        raw_sim.close()
        made.close()
    full, cold, warm = _time_lookups(track, poses)
    rows = [("raw control step (Simulator.step + observe + LineFollower.act)", times["raw"]),
            ("env.step via gymnasium.make + ControllerPolicy", times["make"]),
            ("env.unwrapped.step + ControllerPolicy", times["unwrapped"])]
    return [(name, min(t), statistics.median(t)) for name, t in rows] + [
        ("Track.locate (full search), per call", full, full),
        ("TrackIndex.locate (the env's grid), per call, first pass over a drive (files its cells)", cold, cold),
        ("TrackIndex.locate, per call, the same drive again", warm, warm),
    ]


def format_table(rows: list[tuple[str, float, float]]) -> str:
    raw_best, raw_median = rows[0][1], rows[0][2]
    lines = ["| what | us/step (fastest) | steps/s (fastest) | us/step (median) | over raw (fastest) | over raw (median) |",
             "|---|---:|---:|---:|---:|---:|"]
    for k, (name, best, median) in enumerate(rows):
        if k == 0 or k >= 3:
            over = ("", "")
        else:
            over = (f"{100 * (best - raw_best) / raw_best:+.1f}%", f"{100 * (median - raw_median) / raw_median:+.1f}%")
        rate = f"{1 / best:,.0f}" if k < 3 else ""
        lines.append(f"| {name} | {best * 1e6:.1f} | {rate} | {median * 1e6:.1f} | {over[0]} | {over[1]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return run_command("linetracer-bench env", EnvBenchConfig, argv, _bench)


def _bench(cfg: EnvBenchConfig) -> None:
    rows = run(cfg)
    print(f"LineTracer-v0 on {cfg.track!r}: {cfg.repeats} interleaved runs of {cfg.steps} steps per variant")
    print(format_table(rows))
