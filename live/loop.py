"""The closed loop: an env, a policy that drives, and predictors that run online, one 0.02 s step at a time.

Step k without delay (K = 0):
  1. the camera captures frame i_k (the env's observation);
  2. the policy turns it into the wheel command u_k, which the env executes (`info["command"]`, rad/s, as
     clipped; the same number a dataset records as action[k]);
  3. every predictor steps on (i_k, u_k): it scores its prediction of i_k (made at step k - 1) and predicts
     i_{k+1}. The physics of step 2 has run by then, but nothing of i_{k+1} reaches the model: on a robot
     the model would run while the wheels turn.
So the online figures are those of `model(frames, actions)` on the recorded episode: frames 1..N-1 are
scored, frame 0 has no prediction and the prediction made at the last step has no frame.

Sensor delay K >= 1: frame i_j (with its line sensors and wheel velocities) reaches the policy and the model
at step j + K. At step k:
  - known: frames i_0..i_{k-K}; commands u_0..u_{k-1} (the loop issued them); u_k is what is being decided;
  - the model steps on (i_{k-K}, u_{k-K}) as soon as the frame arrives (its command is K >= 1 steps old)
    and predicts i_{k-K+1}: the one-step stream is scored exactly as without delay, K steps late;
  - delayed driving: the policy sees observation k - K;
  - --compensate: from that state the model runs open loop, feeding its own prediction back as the frame,
    through the K - 1 commands u_{k-K+1}..u_{k-1}, which gives its K-step prediction of i_k; the policy
    sees it binarised at 0.5, with the delayed line sensors and wheel velocities (the comparison is about
    the camera). K model steps per control step in all.
Before the first frame arrives (k < K) the policy sees observation 0 and nothing is compensated.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from collect import keys
from live.online import LatencyHistogram, OnlineModel, PairScore

ROLLOUT_FEEDS = ("soft", "binary")


@dataclass(frozen=True)
class LoopConfig:
    """How one run of `drive` goes: when it ends, the sensor delay and its compensation, pacing, what it keeps."""

    steps: int
    """Control steps to run at most."""
    laps: int = 0
    """Stop once this many laps are completed (0: run `steps` steps)."""
    seed: int = 0
    """Seed of the env reset and of the policy's `reset(seed)`, if it has one."""
    reset_options: dict | None = None
    """`env.reset(options=...)`."""
    sensor_delay: int = 0
    """K: frame i_j reaches the policy and the predictors at step j + K (see the module docstring)."""
    compensate: bool = False
    """With K >= 1: the policy sees the model's K-step open-loop prediction of the current frame."""
    rollout_feed: str = "binary"
    """What the open-loop rollout feeds back as the next frame: binary (binarised at 0.5) or soft."""
    realtime: bool = False
    """Pace the loop at wall-clock speed (one step per control period)."""
    record: bool = False
    """Keep the frames, commands, poses and times in `LoopResult.trace` (memory grows with the run)."""
    progress: bool = False
    """Show a progress bar."""

    def __post_init__(self) -> None:
        for name in ("steps", "laps", "sensor_delay"):
            if getattr(self, name) < (1 if name == "steps" else 0):
                raise ValueError(f"LoopConfig.{name} must be >= {1 if name == 'steps' else 0}, "
                                 f"got {getattr(self, name)}")
        if self.compensate and self.sensor_delay == 0:
            raise ValueError("LoopConfig.compensate needs sensor_delay >= 1")
        if self.rollout_feed not in ROLLOUT_FEEDS:
            raise ValueError(f"LoopConfig.rollout_feed must be one of {', '.join(ROLLOUT_FEEDS)}, "
                             f"got {self.rollout_feed!r}")


@dataclass
class LoopResult:
    """What one run of the loop measured (the running sums start at zero)."""

    predictor: OnlineModel | None = None
    baselines: Sequence[OnlineModel] = ()
    sensor_delay: int = 0
    compensate: bool = False
    steps: int = 0
    terminated: bool = False
    laps: int = 0
    lap_length_m: float = 0.0
    lap_progress_m: float = 0.0
    cross_track_sum_m: float = 0.0
    cross_track_sq_sum_m2: float = 0.0
    cross_track_max_m: float = 0.0
    line_losses: int = 0
    lost_steps: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    """CPU time of the process over the loop (all its threads): on a shared machine, the time the loop would
    take on a core of its own."""
    sim_time_s: float = 0.0
    rollout_latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    compensated: PairScore = field(default_factory=PairScore)
    """The policy's input (the compensated prediction) against the frame the camera sees at the same step."""
    delayed: PairScore = field(default_factory=PairScore)
    """The delayed frame against the frame the camera sees at the same step (what the delay costs in pixels)."""
    trace: dict[str, np.ndarray] | None = None

    @property
    def laps_driven(self) -> float:
        return self.lap_progress_m / self.lap_length_m if self.lap_length_m > 0 else math.nan

    @property
    def cross_track_mean_m(self) -> float:
        return self.cross_track_sum_m / self.steps if self.steps else math.nan

    def metrics(self) -> dict:
        """Everything for metrics.json (plain JSON types)."""
        laps_driven = self.laps_driven
        predictor = self.predictor
        out = {
            "steps": self.steps,
            "sim_time_s": self.sim_time_s,
            "terminated": self.terminated,
            "laps": self.laps,
            "laps_driven": laps_driven,
            "lap_length_m": self.lap_length_m,
            "cross_track_mean_m": self.cross_track_mean_m,
            "cross_track_rms_m": math.sqrt(self.cross_track_sq_sum_m2 / self.steps) if self.steps else math.nan,
            "cross_track_max_m": self.cross_track_max_m,
            "line_losses": self.line_losses,
            "line_losses_per_lap": self.line_losses / laps_driven if laps_driven > 0 else math.nan,
            "line_lost_fraction": self.lost_steps / self.steps if self.steps else math.nan,
            "sensor_delay": self.sensor_delay,
            "compensate": self.compensate,
            "model": {"label": predictor.label, "name": predictor.name, "traced": predictor.traced,
                      **predictor.score.metrics()},
            "model_latency_ms": predictor.latency.metrics_ms(),
            "baselines": {b.label: {"name": b.name, "traced": b.traced, **b.score.metrics(),
                                    "latency_ms": b.latency.metrics_ms()} for b in self.baselines},
            "wall_s": self.wall_s,
            "steps_per_s": self.steps / self.wall_s if self.wall_s > 0 else math.nan,
            "cpu_s": self.cpu_s,
            "steps_per_cpu_s": self.steps / self.cpu_s if self.cpu_s > 0 else math.nan,
        }
        if self.sensor_delay:
            out["delayed_frame_vs_current"] = self.delayed.metrics()
        if self.compensate:
            out["compensated_vs_current"] = self.compensated.metrics()
            out["rollout_latency_ms"] = self.rollout_latency.metrics_ms()
        return out


def lap_length_m(env: gym.Env) -> float:
    """Length of the track's main line if it is closed (a lap), else 0."""
    track = env.unwrapped.track
    main = track.line(track.main_line)
    return main.length_m if main.closed else 0.0


class _SensorHistory:
    """The last `size` frames' readings and commands, by frame index j (each list at slot j % size): what
    the sensors saw at frame j and the command u_j issued after it."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.frames: list[np.ndarray | None] = [None] * size  # (H, W) uint8
        self.line_sensors: list[np.ndarray | None] = [None] * size
        self.wheel_velocity: list[np.ndarray | None] = [None] * size
        self.poses: list[np.ndarray | None] = [None] * size
        self.times_s: list[float] = [0.0] * size
        self.commands: list[torch.Tensor | None] = [None] * size  # (1, 2) float32, rad/s
        self.commands_np: list[np.ndarray | None] = [None] * size  # (2,) float32, rad/s

    def slot(self, frame_index: int) -> int:
        return frame_index % self.size


@torch.no_grad()
def drive(
    env: gym.Env,
    policy: Callable[[dict], np.ndarray],
    predictor: OnlineModel,
    config: LoopConfig,
    *,
    baselines: Sequence[OnlineModel] = (),
    logger=None,
    overlay=None,
    on_step: Callable[[int], None] | None = None,
) -> LoopResult:
    """Reset `env` (seed, options) and the predictors, then run the loop (see the module docstring) as
    `config` says: `config.steps` steps, or until `config.laps` laps are completed (if > 0) or the env ends
    the episode.

    `baselines`: more predictors scored on the same frames (they do not steer); `logger`: a `viz.LiveLogger`
    for the driving predictor's stream (with a delay, logged as frames arrive, at their own step); `overlay`:
    a `live.gui.GuiOverlay`, drawing the one-step prediction (with compensation, the compensated prediction of
    the current frame); `on_step(k)`: called after every step (benchmarks sample memory with it)."""
    delay, compensate = config.sensor_delay, config.compensate
    obs, info = env.reset(seed=config.seed, options=config.reset_options)
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset(config.seed)
    for model in (predictor, *baselines):
        model.reset()
    dt_s = env.unwrapped.sim_config.control_dt_s
    # Frames k - delay .. k are in use at once (delay + 1 slots), and one slot spare.
    history = _SensorHistory(delay + 2)
    result = LoopResult(predictor=predictor, baselines=tuple(baselines), sensor_delay=delay, compensate=compensate,
                        lap_length_m=lap_length_m(env))
    trace = {keys.IMAGE: [], keys.ACTION: [], keys.POSE: [], keys.TIMESTAMP: []} if config.record else None
    attention = logger is not None and predictor.num_layers > 0

    def feed(j: int, next_pose: np.ndarray) -> None:
        """Frame j and command u_j reach the predictors."""
        at = history.slot(j)
        frame, command = history.frames[at], history.commands[at]
        wants = (logger is not None and predictor.has_representations and logger.wants_representations(j))
        predicted, weights, reps = predictor.step(frame, command, attention=attention, internals=wants)
        for b in baselines:
            b.step(frame, command)
        if logger is not None:
            logger.log_step(j, history.times_s[at], frame, history.poses[at], history.wheel_velocity[at],
                            predicted_next=predicted, attention=weights, command=history.commands_np[at],
                            next_pose=next_pose, representations=reps)
        if overlay is not None and not compensate:
            overlay.show(next_pose, predicted)

    bar = tqdm(total=config.steps, disable=not config.progress, desc="linetracer-run", unit="step", mininterval=0.5)
    lost_before = False
    lap_progress_m = 0.0
    t_start, cpu_start = time.perf_counter(), time.process_time()
    try:
        for k in range(config.steps):
            now = history.slot(k)
            history.frames[now], history.poses[now], history.times_s[now] = obs["image"], info["pose"], \
                info["sim_time_s"]
            history.line_sensors[now], history.wheel_velocity[now] = obs["line_sensors"], obs["wheel_velocity"]
            if delay:
                arrived = k - delay  # the frame reaching the policy and the predictors now
                if arrived >= 0:
                    # frame arrived + 1 <= k has been captured: its pose is known
                    feed(arrived, history.poses[history.slot(arrived + 1)])
                seen = history.slot(max(arrived, 0))
                image = history.frames[seen]
                if arrived >= 0:
                    result.delayed.add(image, history.frames[now])
                    if compensate:
                        t0 = time.perf_counter()
                        since = [history.commands[history.slot(i)] for i in range(arrived + 1, k)]
                        predicted_now = predictor.rollout(since, config.rollout_feed)  # (H, W)
                        result.rollout_latency.add(time.perf_counter() - t0)
                        result.compensated.add(predicted_now, history.frames[now])
                        image = (predicted_now > 0.5).astype(np.uint8)
                        if overlay is not None:  # what steers: the prediction of the floor under the car now
                            overlay.show(history.poses[now], predicted_now)
                policy_obs = {"image": image, "line_sensors": history.line_sensors[seen],
                              "wheel_velocity": history.wheel_velocity[seen]}
            else:
                policy_obs = obs
            action = policy(policy_obs)
            obs, _, terminated, truncated, info = env.step(action)
            command = np.asarray(info["command"], dtype=np.float32).reshape(2)  # u_k, rad/s
            history.commands_np[now] = command
            history.commands[now] = torch.from_numpy(command.reshape(1, 2))  # (1, 2)
            if trace is not None:
                trace[keys.IMAGE].append(history.frames[now])
                trace[keys.ACTION].append(command)
                trace[keys.POSE].append(history.poses[now])
                trace[keys.TIMESTAMP].append(history.times_s[now])
            if delay == 0:
                feed(k, info["pose"])
            cross = abs(float(info["cross_track_m"]))
            result.cross_track_sum_m += cross
            result.cross_track_sq_sum_m2 += cross * cross
            if cross > result.cross_track_max_m:
                result.cross_track_max_m = cross
            lost = info["line_lost_s"] > 0
            if lost:
                result.lost_steps += 1
                if not lost_before:
                    result.line_losses += 1
            lost_before = lost
            lap_progress_m = float(info["lap_progress_m"])
            result.laps = int(info["laps"])
            result.steps = k + 1
            bar.update(1)
            if on_step is not None:
                on_step(k)
            if config.realtime:
                wait_s = t_start + (k + 1) * dt_s - time.perf_counter()
                if wait_s > 0:
                    time.sleep(wait_s)
            if terminated or truncated:
                result.terminated = bool(terminated)
                break
            if config.laps and result.laps >= config.laps:
                break
    finally:
        bar.close()
    result.wall_s = time.perf_counter() - t_start
    result.cpu_s = time.process_time() - cpu_start
    result.lap_progress_m = lap_progress_m
    result.sim_time_s = float(info["sim_time_s"])
    if trace is not None:
        result.trace = {key: np.stack(v) if v else np.zeros((0,)) for key, v in trace.items()}
    return result
