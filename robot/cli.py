"""`linetracer-sim`: drive the car around a track with the line-following controller and print what
was measured (laps, tracking error, line losses, how fast the camera frames change, speed)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import tyro

from robot.command import run_command
from robot.controller import controller_config
from robot.drive import drive
from robot.sim import SimConfig
from robot.tracks import resolve_track


@dataclass(frozen=True)
class SimCommand:
    """Drive the line tracer and print measurements."""

    track: str = "base"
    """Built-in track (base, variant1, variant2, variant3, junction, random, procedural) or a .json track file."""
    steps: int = 2000
    """Control steps of 0.02 s to drive (2000 = 40 s, about one lap of the base track)."""
    seed: int = 0
    """Seed of the controller's exploration noise and branch choices, and of the random and procedural tracks."""
    explore: Annotated[bool, tyro.conf.arg(aliases=("--exploration",))] = True
    """Exploration perturbations of the wheel commands (off: pure line following). `--exploration`, the
    old spelling, still works."""
    gui: bool = False
    """Open PyBullet's window."""


PROG = "linetracer-sim"


def run(cmd: SimCommand) -> list[str]:
    # Validated here rather than in __post_init__, so a bad flag is one line, not tyro's error box.
    if cmd.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {cmd.steps}")
    track = resolve_track(cmd.track, seed=cmd.seed)
    report = drive(track, cmd.steps, cmd.seed, SimConfig(gui=cmd.gui), controller_config(cmd.explore))
    return report.lines()


def main(argv: list[str] | None = None) -> int:
    return run_command(PROG, SimCommand, argv, lambda cmd: print(*run(cmd), sep="\n"))


if __name__ == "__main__":
    raise SystemExit(main())
