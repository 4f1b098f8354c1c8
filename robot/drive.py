"""Drive the controller around a track and measure what happened (used by `linetracer-sim` and tests)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from robot.controller import ControllerConfig, LineFollower
from robot.sim import SimConfig, Simulator
from robot.track import Track


@dataclass
class DriveReport:
    """Figures of one drive: progress, tracking quality, and how much the camera frames change."""

    track: str
    steps: int
    sim_time_s: float
    laps: float
    mean_abs_cross_track_m: float
    max_abs_cross_track_m: float
    line_lost_steps: int
    line_losses: int  # separate episodes of the camera seeing no line
    changed_pixel_fraction: float  # mean fraction of the 96 pixels that flip per step
    centroid_shift_px_curve: float  # mean |line centroid shift| per step, per row, in curves
    centroid_shift_px_straight: float
    steps_per_s: float
    lines_visited: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [
            f"track {self.track}: {self.steps} steps ({self.sim_time_s:.1f} s sim), {self.laps:.2f} laps",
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


def drive(track: Track, steps: int, seed: int = 0, sim_config: SimConfig | None = None,
          controller_config: ControllerConfig | None = None) -> DriveReport:
    """Run the controller for `steps` control steps from the track's start pose and measure."""
    sim = Simulator(track, sim_config)
    ctl = LineFollower(controller_config, sim.config.car, sim.config.camera, seed=seed)
    main = track.line(track.main_line)
    progress, last_s = 0.0, None
    cross, lost_steps, losses, was_lost = [], 0, 0, False
    changed, shift_curve, shift_straight = [], [], []
    visited = {name: 0 for name in track.line_names()}
    prev_image, prev_centroids = None, None
    t0 = time.perf_counter()
    try:
        for _ in range(steps):
            obs = sim.observe()
            cmd = sim.step(ctl.act(obs.image, obs.line_sensors))
            where = track.locate(obs.pose[:2])
            visited[where.line] += 1
            cross.append(abs(where.cross_track_m))
            if where.line == track.main_line:
                if last_s is not None:
                    ds = (where.s_m - last_s + main.length_m / 2) % main.length_m - main.length_m / 2
                    progress += ds if abs(ds) < 0.05 else 0.0
                last_s = where.s_m
            else:
                last_s = None
            lost = not obs.image.any()
            lost_steps += lost
            losses += lost and not was_lost
            was_lost = lost
            centroids = _row_centroids(obs.image)
            if prev_image is not None:
                changed.append(float((obs.image != prev_image).mean()))
                shift = np.nanmean(np.abs(centroids - prev_centroids)) if np.isfinite(centroids - prev_centroids).any() else np.nan
                _, yaw_rate = sim.config.car.body_velocity(cmd)
                (shift_curve if abs(yaw_rate) > 0.3 else shift_straight).append(shift)
            prev_image, prev_centroids = obs.image, centroids
    finally:
        sim.close()
    elapsed = time.perf_counter() - t0
    return DriveReport(
        track=track.name, steps=steps, sim_time_s=steps * sim.config.control_dt_s,
        laps=progress / main.length_m,
        mean_abs_cross_track_m=float(np.mean(cross)), max_abs_cross_track_m=float(np.max(cross)),
        line_lost_steps=int(lost_steps), line_losses=int(losses),
        changed_pixel_fraction=float(np.mean(changed)) if changed else 0.0,
        centroid_shift_px_curve=float(np.nanmean(shift_curve)) if shift_curve else math.nan,
        centroid_shift_px_straight=float(np.nanmean(shift_straight)) if shift_straight else math.nan,
        steps_per_s=steps / elapsed, lines_visited=visited,
    )
