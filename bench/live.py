"""`linetracer-bench live [perf|loop|memory]`: the speed of the closed loop with the predictor online.

perf (the default) = loop + memory:
  (a) loop: control steps/s on one thread: env + controller + copy_last (the loop without a real model), + the
      model online (eager, TorchScript-traced, and the C step linetracer-run uses), + Rerun logging of every
      step to a file; the logged rate as a fraction of the unlogged one, and the model's per-step latency
      (median, p99).
      Goals: >= 1,000 steps/s with the model online (20x real time); logging keeps >= 70% of that.
  (b) memory: RSS sampled every 1,000 steps of one long run (no logging, then with logging), and its slope
      by least squares over the second half (`--memory-steps 100000` for the full check).
How well compensation drives with a delayed camera is a finding, not a speed: section 8 of
`linetracer-report` (report/delay.py).

    linetracer-bench live --checkpoint runs/mtafa

The model is --checkpoint, else the shipped one, else a quick one trained here on a fresh small dataset
(the output says so; its figures are then only a smoke test).
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from envs import ControllerPolicy, LineTracerEnv
from live.cli import footprint_car
from live.loop import LoopConfig, drive
from live.config import LiveError
from live.predictors import load_checkpoint_model, shipped_checkpoint
from live.online import OnlineModel
from model import ModelConfig, build_model
from robot import ControllerConfig
from viz import LiveLogger, live_blueprint, open_recording
from commandline import run_command

GOAL_STEPS_PER_S = 1000
GOAL_LOGGED_FRACTION = 0.7


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return math.nan


def _quick_checkpoint(workdir: Path) -> Path:
    """Collect a small dataset and train mtafa briefly on it (a smoke-test model, not a good one)."""
    from collect import CollectConfig
    from collect import run as collect
    from train.config import TrainConfig
    from train.trainer import run as train

    data = workdir / "quick.zarr"
    collect(CollectConfig(out=str(data), variants="base,junction", episodes=2, steps=400, seed=0, progress=False))
    result = train(TrainConfig(data=data, out=workdir / "quick-run", steps=150, batch=8, window=10, eval_every=150,
                               log_every=0, rerun="none", progress=False, threads=1))
    return result.checkpoint


def _checkpoint(arg: str | None, workdir: Path) -> tuple[Path, str]:
    if arg:
        return Path(arg), "given"
    try:
        return shipped_checkpoint(), "shipped"
    except LiveError:
        print("no --checkpoint and no shipped model: training a quick one (150 steps on 2x2x400 frames); "
              "its figures are a smoke test only")
        return _quick_checkpoint(workdir), "trained here (quick)"


def _env(track: str = "base", timeout_s: float = 1.0) -> LineTracerEnv:
    return LineTracerEnv(track=track, track_seed=0, lost_line_timeout_s=timeout_s)


def _best_rate(run, repeats: int) -> tuple[float, float, dict]:
    """Best-of-`repeats` steps per wall second (the least disturbed run on a shared machine) and per CPU second
    of the process (all its threads; what a core of its own would give), and the best run's metrics (taken at
    once: the predictor's scores and latencies restart with the next run). Both times include the run's
    set-up and, with logging, the final flush."""
    best, best_cpu, best_metrics = 0.0, 0.0, {}
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = run()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        best_cpu = max(best_cpu, result.steps / cpu)
        if result.steps / wall > best:
            best, best_metrics = result.steps / wall, result.metrics()
    return best, best_cpu, best_metrics


def _loop(model: torch.nn.Module, steps: int, repeats: int, workdir: Path) -> None:
    env = _env()
    policy = ControllerPolicy(env, config=ControllerConfig().without_noise())
    copy_last = OnlineModel(build_model("copy_last", ModelConfig(image_shape=tuple(model.config.image_shape))),
                            "copy_last")
    eager = OnlineModel(model, "eager", jit=False)
    traced = OnlineModel(model, "traced", jit=True, native=False)
    fast = OnlineModel(model, "fast", jit=True)  # what linetracer-run steps: the C step where it can
    num_layers, num_units = max(fast.num_layers, 1), max(fast.num_units, 1)
    env.reset(seed=0)
    foot, track = footprint_car(env), env.unwrapped.track

    def plain(predictor):
        return lambda: drive(env, policy, predictor, LoopConfig(steps=steps))

    def logged():
        sink = open_recording("linetracer-bench-live", "file", workdir / "bench.rrd",
                              live_blueprint(num_layers, num_units))
        logger = LiveLogger(sink.stream, num_layers=num_layers, num_units=num_units, footprint_car=foot,
                            track_lines=[line.vertices_m for line in track.lines], line_width_m=track.width_m)
        try:
            return drive(env, policy, fast, LoopConfig(steps=steps), logger=logger)
        finally:  # the final flush and the file's footer are part of logging's cost
            logger.close()
            sink.close()

    rows = [("env + controller + copy_last (no real model)", *_best_rate(plain(copy_last), repeats)),
            ("+ model online, eager step", *_best_rate(plain(eager), repeats)),
            ("+ model online, TorchScript-traced step", *_best_rate(plain(traced), repeats)),
            (f"+ model online, {fast.form} step (linetracer-run)", *_best_rate(plain(fast), repeats)),
            ("+ model online + Rerun file logging every step", *_best_rate(logged, repeats))]
    print(f"(a) closed loop on track base, {steps} steps x {repeats} runs (best), torch threads "
          f"{torch.get_num_threads()}, model {model.name}\n")
    print(f"load average at the start: {' / '.join(f'{v:.1f}' for v in os.getloadavg())} on {os.cpu_count()} CPUs\n")
    print("| loop | steps/s (wall) | steps per CPU-s | x real time (wall) | model step median ms | p99 ms |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, rate, cpu_rate, metrics in rows:
        lat = metrics["model_latency_ms"]
        print(f"| {name} | {rate:,.0f} | {cpu_rate:,.0f} | {rate * 0.02:.1f} | {lat['median_ms']:.3f} | "
              f"{lat['p99_ms']:.3f} |")
    for i, clock in ((1, "wall"), (2, "CPU")):
        online, logged_rate = rows[3][i], rows[4][i]
        fraction = logged_rate / online
        print(f"\n{clock}: model online {online:,.0f} steps/s (goal >= {GOAL_STEPS_PER_S:,}: "
              f"{'met' if online >= GOAL_STEPS_PER_S else 'NOT met'}); with logging {fraction:.1%} of it "
              f"(goal >= {GOAL_LOGGED_FRACTION:.0%}: {'met' if fraction >= GOAL_LOGGED_FRACTION else 'NOT met'}); "
              f"{fast.form} step {rows[3][i] / rows[1][i]:.2f}x the eager loop, the trace "
              f"{rows[2][i] / rows[1][i]:.2f}x")
    if not traced.traced:
        print("(tracing failed: the traced row steps eagerly)")
    env.close()


def _memory(model: torch.nn.Module, memory_steps: int, workdir: Path) -> None:
    fast = OnlineModel(model, model.name)
    num_layers, num_units = max(fast.num_layers, 1), max(fast.num_units, 1)
    print(f"(b) memory over {memory_steps:,} steps (RSS sampled every 1,000 steps; slope over the second half)\n")
    print("| run | RSS at 1k steps MiB | RSS at the end MiB | slope MiB per 100k steps | steps |")
    print("|---|---:|---:|---:|---:|")
    for label, with_logging in (("model online, no logging", False), ("model online + Rerun file logging", True)):
        samples: list[tuple[int, float]] = []

        def sample(k: int) -> None:
            if (k + 1) % 1000 == 0:
                samples.append((k + 1, _rss_mib()))

        long_env = _env(timeout_s=math.inf)
        long_policy = ControllerPolicy(long_env, config=ControllerConfig().without_noise())
        long_env.reset(seed=0)
        foot, track = footprint_car(long_env), long_env.unwrapped.track
        sink = logger = None
        if with_logging:
            sink = open_recording("linetracer-bench-live", "file", workdir / "memory.rrd",
                                  live_blueprint(num_layers, num_units))
            logger = LiveLogger(sink.stream, num_layers=num_layers, num_units=num_units, footprint_car=foot,
                                track_lines=[line.vertices_m for line in track.lines], line_width_m=track.width_m)
        try:
            result = drive(long_env, long_policy, fast, LoopConfig(steps=memory_steps), logger=logger,
                           on_step=sample)
        finally:
            if logger is not None:
                logger.close()
                sink.close()
            long_env.close()
        half = samples[len(samples) // 2:]
        slope = math.nan
        if len(half) >= 2:
            x = np.array([s for s, _ in half], dtype=np.float64)
            y = np.array([r for _, r in half])
            slope = float(np.polyfit(x, y, 1)[0]) * 100_000
        first, end = (samples[0][1], samples[-1][1]) if samples else (math.nan, _rss_mib())
        print(f"| {label} | {first:.1f} | {end:.1f} | {slope:+.2f} | {result.steps:,} |")


@dataclass(frozen=True)
class LiveBenchConfig:
    """The closed loop's speed and memory."""

    what: tyro.conf.Positional[Literal["perf", "loop", "memory"]] = "perf"
    """perf = loop + memory (the default)."""
    checkpoint: str | None = None
    """Model checkpoint (default: the shipped one, else a quick one)."""
    steps: int = 3000
    """(a) Control steps per timed run."""
    repeats: int = 3
    """(a) Timed runs per row (the best is kept)."""
    memory_steps: int = 20000
    """(b) Steps of the long run (100000 for the full check)."""

    def __post_init__(self) -> None:
        if self.steps < 1 or self.repeats < 1 or self.memory_steps < 1000:
            raise ValueError(f"--steps and --repeats must be >= 1 and --memory-steps >= 1000, got {self.steps}, "
                             f"{self.repeats}, {self.memory_steps}")


def main(argv: list[str] | None = None) -> int:
    return run_command("linetracer-bench live", LiveBenchConfig, argv, _bench)


def _bench(args: LiveBenchConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="linetracer-bench-live-") as tmp:
        workdir = Path(tmp)
        path, origin = _checkpoint(args.checkpoint, workdir)
        model, ckpt = load_checkpoint_model(path)
        print(f"model: {ckpt['model_name']} from {path} ({origin}, step {ckpt['step']})\n")
        parts = {"perf": ("loop", "memory")}.get(args.what, (args.what,))
        for i, part in enumerate(parts):
            if i:
                print()
            if part == "loop":
                _loop(model, args.steps, args.repeats, workdir)
            else:
                _memory(model, args.memory_steps, workdir)


if __name__ == "__main__":
    raise SystemExit(main())
