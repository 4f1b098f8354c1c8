"""`linetracer-bench sim`: control steps per second of the simulator, in one run.

Rows: physics only (5 substeps of 1/250 s replaying recorded commands), physics + line sensors,
physics + line sensors + camera + controller (the full control step), and the full step's rate as a
fraction of physics only. Commands are recorded from a full-step run first and replayed, so every row
simulates the same motion.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

from commandline import run_command
from robot import LineFollower, Simulator, make_track


@dataclass(frozen=True)
class SimBenchConfig:
    """Control steps per second of the simulator."""

    track: str = "base"
    """Built-in track to drive."""
    steps: int = 2000
    """Control steps per timed run."""
    repeats: int = 5
    """Timed runs per row (the best is kept)."""

    def __post_init__(self) -> None:
        if self.steps < 1 or self.repeats < 1:
            raise ValueError(f"--steps and --repeats must be >= 1, got {self.steps}, {self.repeats}")


def _rate(fn, steps: int, repeats: int) -> float:
    """Best-of-`repeats` steps per CPU-second of this thread: the loop is single-threaded, and CPU time
    does not count the time other processes hold the core (this machine is often shared)."""
    best = 0.0
    for _ in range(repeats):
        t0 = time.thread_time()
        fn(steps)
        best = max(best, steps / (time.thread_time() - t0))
    return best


def main(argv: list[str] | None = None) -> int:
    return run_command("linetracer-bench sim", SimBenchConfig, argv, _bench)


def _bench(args: SimBenchConfig) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sim = Simulator(make_track(args.track))
    ctl = LineFollower(seed=0)

    commands = []
    obs = sim.observe()
    for _ in range(args.steps):
        cmd = ctl.act(obs.image, obs.line_sensors)
        commands.append(cmd)
        sim.step(cmd)
        obs = sim.observe()

    def physics(n: int) -> None:
        sim.reset()
        for k in range(n):
            sim.step(commands[k])

    def physics_sensors(n: int) -> None:
        sim.reset()
        for k in range(n):
            sim.read_line_sensors()
            sim.step(commands[k])

    def full(n: int) -> None:
        sim.reset()
        ctl.reset(0)
        for _ in range(n):
            o = sim.observe()
            sim.step(ctl.act(o.image, o.line_sensors))

    rows = [
        ("physics only", _rate(physics, args.steps, args.repeats)),
        ("physics + line sensors", _rate(physics_sensors, args.steps, args.repeats)),
        ("physics + sensors + camera + controller", _rate(full, args.steps, args.repeats)),
    ]
    sim.close()
    base = rows[0][1]
    print(f"track {args.track}, {args.steps} control steps x {args.repeats} runs (best), 5 substeps of 1/250 s,"
          " rates in steps per CPU-second of one core\n")
    print("| step | steps/s | vs physics only |")
    print("|---|---:|---:|")
    for name, rate in rows:
        print(f"| {name} | {rate:,.0f} | {rate / base:.1%} |")
    full_rate = rows[-1][1]
    print(f"\nfull step: {full_rate:,.0f} steps/s (goal >= 2,500), {full_rate / base:.1%} of physics only (goal >= 85%)")
