"""`linetracer-sim`: drive the car around a track with the line-following controller, through the one episode
loop (`envs.episode`, as a recorded episode is driven), and print what was measured: laps, tracking error,
line losses, how fast the camera frames change, speed."""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from commandline import run_command
from envs.episode import run_episode
from envs.line_tracer import ControllerPolicy, LineTracerEnv
from robot import SimConfig, controller_config
from robot.tracks import check_track_spec

PROG = "linetracer-sim"
# A step whose commanded yaw rate exceeds this (rad/s) is in a curve, for the frames' centroid shift.
CURVE_YAW_RATE_RAD_S = 0.3


@dataclass(frozen=True)
class SimCommand:
    """Drive the line tracer and print measurements."""

    track: str = "base"
    """Built-in track (base, variant1, variant2, variant3, junction, random, procedural) or a .json track file."""
    steps: int = 2000
    """Control steps of 0.02 s to drive (2000 = 40 s, about one lap of the base track)."""
    seed: int = 0
    """Seed of the controller's exploration noise and branch choices, and of the random and procedural tracks."""
    explore: bool = True
    """Exploration perturbations of the wheel commands (off: pure line following)."""
    gui: bool = False
    """Open PyBullet's window (needs a display)."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.steps}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        check_track_spec(self.track)
        if self.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            # PyBullet ends the whole process when its GUI finds no X server: refuse first.
            raise ValueError("--gui opens PyBullet's window, which needs a display (DISPLAY is unset)")


@dataclass
class DriveReport:
    """Figures of one drive: progress, tracking quality, and how much the camera frames change."""

    track: str
    steps: int
    sim_time_s: float
    laps: int  # completed laps of the main line, as the env's info["laps"] and a dataset's meta/laps
    lap_progress_m: float  # progress along the main line, as the env's info["lap_progress_m"]
    mean_abs_cross_track_m: float
    max_abs_cross_track_m: float
    # Frames the controller acted on with the line out of sight, and runs of them: a dataset's meta/line_losses.
    line_lost_steps: int
    line_losses: int
    changed_pixel_fraction: float  # mean fraction of the 96 pixels that flip per step
    centroid_shift_px_curve: float  # mean |line centroid shift| per step, per row, in curves
    centroid_shift_px_straight: float
    steps_per_s: float
    lines_visited: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [
            f"track {self.track}: {self.steps} steps ({self.sim_time_s:.1f} s sim), {self.laps} laps completed "
            f"({self.lap_progress_m:.2f} m along the main line)",
            f"cross-track error: mean {self.mean_abs_cross_track_m * 100:.2f} cm, max {self.max_abs_cross_track_m * 100:.2f} cm",
            f"line lost: {self.line_lost_steps} steps in {self.line_losses} losses",
            f"camera: {self.changed_pixel_fraction:.2%} of pixels change per step; line centroid moves "
            f"{self.centroid_shift_px_curve:.2f} px/step in curves, {self.centroid_shift_px_straight:.2f} px/step on straights",
            f"lines driven (steps): {self.lines_visited}",
            f"speed: {self.steps_per_s:,.0f} control steps/s (with ground-truth bookkeeping)",
        ]


def _row_centroids(image: np.ndarray) -> np.ndarray:
    on = image.sum(axis=1)
    cols = np.arange(image.shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(on > 0, (image * cols).sum(axis=1) / on, np.nan)


def drive(track: str, steps: int, seed: int = 0, sim_config: SimConfig | None = None,
          explore: bool = True) -> DriveReport:
    """Drive the controller for `steps` control steps (fewer if the car leaves the arena; losing the line does
    not end the drive) from the start pose of `track` (a built-in name, with `seed` for the random and
    procedural ones, or a .json file) and measure."""
    env = LineTracerEnv(track=track, track_seed=seed, lost_line_timeout_s=math.inf, sim_config=sim_config)
    car = env.sim_config.car
    visited: dict[str, int] = {}
    changed, shift_curve, shift_straight = [], [], []
    previous: list = []  # the last frame and its row centroids

    def measure(k: int, obs: dict, info: dict, action: np.ndarray, next_info: dict) -> None:
        visited[info["line"]] = visited.get(info["line"], 0) + 1
        image = obs["image"]
        centroids = _row_centroids(image)
        if previous:
            prev_image, prev_centroids = previous
            changed.append(float((image != prev_image).mean()))
            moved = centroids - prev_centroids
            shift = np.nanmean(np.abs(moved)) if np.isfinite(moved).any() else np.nan
            _, yaw_rate = car.body_velocity(next_info["command"])
            (shift_curve if abs(yaw_rate) > CURVE_YAW_RATE_RAD_S else shift_straight).append(shift)
        previous[:] = [image, centroids]

    try:
        episode = run_episode(env, ControllerPolicy(env, config=controller_config(explore)), steps, seed=seed,
                              on_step=measure)
        name, lines = env.track.name, env.track.line_names()
    finally:
        env.close()
    return DriveReport(
        track=name, steps=episode.steps, sim_time_s=episode.sim_time_s,
        laps=episode.laps, lap_progress_m=episode.lap_progress_m,
        mean_abs_cross_track_m=episode.cross_track_mean_m, max_abs_cross_track_m=episode.cross_track_max_m,
        line_lost_steps=episode.line_lost_steps, line_losses=episode.line_losses,
        changed_pixel_fraction=float(np.mean(changed)) if changed else 0.0,
        centroid_shift_px_curve=float(np.nanmean(shift_curve)) if shift_curve else math.nan,
        centroid_shift_px_straight=float(np.nanmean(shift_straight)) if shift_straight else math.nan,
        steps_per_s=episode.steps / episode.wall_s, lines_visited={line: visited.get(line, 0) for line in lines},
    )


def run(cmd: SimCommand) -> list[str]:
    return drive(cmd.track, cmd.steps, cmd.seed, SimConfig(gui=cmd.gui), cmd.explore).lines()


def main(argv: list[str] | None = None) -> int:
    return run_command(PROG, SimCommand, argv, lambda cmd: print(*run(cmd), sep="\n"))


if __name__ == "__main__":
    raise SystemExit(main())
