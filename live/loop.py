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
from envs import Episode, run_episode
from live.online import LatencyHistogram, OnlineModel
from train.scoring import ROLLOUT_FEEDS, FrameErrors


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
    """What one run of the loop measured: the episode (`envs.Episode`: steps, laps, line losses, cross-track
    error, times) and the predictors' scores."""

    episode: Episode = field(default_factory=Episode)
    predictor: OnlineModel | None = None
    baselines: Sequence[OnlineModel] = ()
    sensor_delay: int = 0
    compensate: bool = False
    rollout_latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    compensated: FrameErrors = field(default_factory=FrameErrors)
    """The policy's input (the compensated prediction) against the frame the camera sees at the same step."""
    delayed: FrameErrors = field(default_factory=FrameErrors)
    """The delayed frame against the frame the camera sees at the same step (what the delay costs in pixels)."""
    trace: dict[str, np.ndarray] | None = None

    @property
    def steps(self) -> int:
        return self.episode.steps

    @property
    def terminated(self) -> bool:
        return self.episode.terminated

    def metrics(self) -> dict:
        """Everything for metrics.json (plain JSON types)."""
        ep, predictor = self.episode, self.predictor
        laps_driven = ep.laps_driven
        out = {
            "steps": ep.steps,
            "sim_time_s": ep.sim_time_s,
            "terminated": ep.terminated,
            "laps": ep.laps,
            "laps_driven": laps_driven,
            "lap_length_m": ep.lap_length_m,
            "cross_track_mean_m": ep.cross_track_mean_m,
            "cross_track_rms_m": ep.cross_track_rms_m,
            "cross_track_max_m": ep.cross_track_max_m,
            "line_losses": ep.line_losses,
            "line_losses_per_lap": ep.line_losses / laps_driven if laps_driven > 0 else math.nan,
            "line_lost_fraction": ep.line_lost_steps / ep.steps if ep.steps else math.nan,
            "sensor_delay": self.sensor_delay,
            "compensate": self.compensate,
            "model": {"label": predictor.label, "name": predictor.name, "traced": predictor.traced,
                      "form": predictor.form,
                      **predictor.score.metrics()},
            "model_latency_ms": predictor.latency.metrics_ms(),
            "baselines": {b.label: {"name": b.name, "traced": b.traced, "form": b.form, **b.score.metrics(),
                                    "latency_ms": b.latency.metrics_ms()} for b in self.baselines},
            "wall_s": ep.wall_s,
            "steps_per_s": ep.steps / ep.wall_s if ep.wall_s > 0 else math.nan,
            "cpu_s": ep.cpu_s,
            "steps_per_cpu_s": ep.steps / ep.cpu_s if ep.cpu_s > 0 else math.nan,
        }
        if self.sensor_delay:
            out["delayed_frame_vs_current"] = self.delayed.metrics()
        if self.compensate:
            out["compensated_vs_current"] = self.compensated.metrics()
            out["rollout_latency_ms"] = self.rollout_latency.metrics_ms()
        return out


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
    """Reset the predictors and run the one episode loop (`envs.run_episode`, which resets `env` and the policy
    with `config.seed`) as `config` says: `config.steps` steps, or until `config.laps` laps are completed (if
    > 0) or the env ends the episode. This adds only the predictors, the delay and the compensation (see the
    module docstring), on the loop's two hooks.

    `baselines`: more predictors scored on the same frames (they do not steer); `logger`: a `viz.LiveLogger`
    for the driving predictor's stream (with a delay, logged as frames arrive, at their own step); `overlay`:
    a `live.gui.GuiOverlay`, drawing the one-step prediction (with compensation, the compensated prediction of
    the current frame); `on_step(k)`: called after every step (benchmarks sample memory with it)."""
    delay, compensate = config.sensor_delay, config.compensate
    for model in (predictor, *baselines):
        model.reset()
    # Frames k - delay .. k are in use at once (delay + 1 slots), and one slot spare.
    history = _SensorHistory(delay + 2)
    result = LoopResult(predictor=predictor, baselines=tuple(baselines), sensor_delay=delay, compensate=compensate)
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

    def sees(k: int, obs: dict, info: dict) -> dict:
        """Frame k is captured: keep it; returns what the policy sees (with a delay, frame k - K or the model's
        compensation of it)."""
        now = history.slot(k)
        history.frames[now], history.poses[now], history.times_s[now] = obs["image"], info["pose"], info["sim_time_s"]
        history.line_sensors[now], history.wheel_velocity[now] = obs["line_sensors"], obs["wheel_velocity"]
        if not delay:
            return obs
        arrived = k - delay  # the frame reaching the policy and the predictors now
        if arrived >= 0:
            feed(arrived, history.poses[history.slot(arrived + 1)])  # frame arrived + 1 <= k is captured
        seen = history.slot(max(arrived, 0))
        image = history.frames[seen]
        if arrived >= 0:
            result.delayed.add(image[None], history.frames[now][None])
            if compensate:
                t0 = time.perf_counter()
                since = [history.commands[history.slot(i)] for i in range(arrived + 1, k)]
                predicted_now = predictor.rollout(since, config.rollout_feed)  # (H, W)
                result.rollout_latency.add(time.perf_counter() - t0)
                result.compensated.add(predicted_now[None], history.frames[now][None])
                image = (predicted_now > 0.5).astype(np.uint8)
                if overlay is not None:  # what steers: the prediction of the floor under the car now
                    overlay.show(history.poses[now], predicted_now)
        return {"image": image, "line_sensors": history.line_sensors[seen],
                "wheel_velocity": history.wheel_velocity[seen]}

    def stepped(k: int, obs: dict, info: dict, action: np.ndarray, next_info: dict) -> None:
        """u_k was applied; without a delay the predictors step on (i_k, u_k) now."""
        now = history.slot(k)
        command = np.asarray(next_info["command"], dtype=np.float32).reshape(2)  # u_k, rad/s
        history.commands_np[now] = command
        history.commands[now] = torch.from_numpy(command.reshape(1, 2))  # (1, 2)
        if trace is not None:
            trace[keys.IMAGE].append(history.frames[now])
            trace[keys.ACTION].append(command)
            trace[keys.POSE].append(history.poses[now])
            trace[keys.TIMESTAMP].append(history.times_s[now])
        if delay == 0:
            feed(k, next_info["pose"])
        bar.update(1)
        if on_step is not None:
            on_step(k)

    bar = tqdm(total=config.steps, disable=not config.progress, desc="linetracer-run", unit="step", mininterval=0.5)
    try:
        result.episode = run_episode(env, policy, config.steps, seed=config.seed, options=config.reset_options,
                                     laps=config.laps, realtime=config.realtime, sees=sees, on_step=stepped)
    finally:
        bar.close()
    if trace is not None:
        result.trace = {key: np.stack(v) if v else np.zeros((0,)) for key, v in trace.items()}
    return result
