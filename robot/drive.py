"""Drive the controller around a track and measure what happened (used by `linetracer-sim` and tests).

Laps and line losses are counted as `LineTracer-v0` and the datasets count them (`robot.laps`): the
same drive gives the same numbers here and in a recorded episode.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from robot.controller import ControllerConfig, LineFollower
from robot.laps import LapCounter, LostLine
from robot.sim import SimConfig, Simulator
from robot.track import Track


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
    # Frames the controller acted on with the line out of sight (camera and line sensors all zero; the
    # first frame never counts, as at the env's reset), and runs of them: a dataset's meta/line_losses.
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


def _as_env_action(command_rad_s: np.ndarray, max_wheel_rad_s: float) -> np.ndarray:
    """The command as it reaches the wheels through `LineTracer-v0` (`envs.ControllerPolicy`'s action:
    float32 fractions of the wheel limit, clipped to [-1, 1]; the env scales it back), so a drive here is
    a recorded episode's to the bit: the rounding alone makes two drives part where the line is lost."""
    scale = 1.0 / max_wheel_rad_s
    left, right = command_rad_s.tolist()
    action = np.array((min(max(left * scale, -1.0), 1.0), min(max(right * scale, -1.0), 1.0)), dtype=np.float32)
    left, right = action.tolist()
    return np.array((left * max_wheel_rad_s, right * max_wheel_rad_s))


def drive(track: Track, steps: int, seed: int = 0, sim_config: SimConfig | None = None,
          controller_config: ControllerConfig | None = None) -> DriveReport:
    """Run the controller for `steps` control steps from the track's start pose and measure."""
    sim = Simulator(track, sim_config)
    ctl = LineFollower(controller_config, sim.config.car, sim.config.camera, seed=seed)
    laps = LapCounter(track.line(track.main_line))
    out_of_sight = LostLine((sim.config.camera.rows, sim.config.camera.cols), len(sim.config.line_sensors.points_car()))
    max_wheel = sim.config.car.max_wheel_vel_rad_s
    cross, lost_steps, losses, was_lost = [], 0, 0, False
    changed, shift_curve, shift_straight = [], [], []
    visited = {name: 0 for name in track.line_names()}
    prev_image, prev_centroids = None, None
    t0 = time.perf_counter()
    try:
        obs = sim.observe()
        x, y, _ = obs.pose.tolist()
        laps.reset(laps.nearest_s_m(x, y))
        out_of_sight.reset()
        for _ in range(steps):
            cmd = sim.step(_as_env_action(ctl.act(obs.image, obs.line_sensors), max_wheel))
            where = track.locate(obs.pose[:2])
            visited[where.line] += 1
            cross.append(abs(where.cross_track_m))
            lost = out_of_sight.steps > 0  # this frame's, counted when it was observed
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
            obs = sim.observe()
            x, y, _ = obs.pose.tolist()
            laps.update(x, y, laps.nearest_s_m(x, y))
            out_of_sight.update(obs.image, obs.line_sensors)
    finally:
        sim.close()
    elapsed = time.perf_counter() - t0
    return DriveReport(
        track=track.name, steps=steps, sim_time_s=steps * sim.config.control_dt_s,
        laps=laps.laps, lap_progress_m=laps.progress_m,
        mean_abs_cross_track_m=float(np.mean(cross)), max_abs_cross_track_m=float(np.max(cross)),
        line_lost_steps=int(lost_steps), line_losses=int(losses),
        changed_pixel_fraction=float(np.mean(changed)) if changed else 0.0,
        centroid_shift_px_curve=float(np.nanmean(shift_curve)) if shift_curve else math.nan,
        centroid_shift_px_straight=float(np.nanmean(shift_straight)) if shift_straight else math.nan,
        steps_per_s=steps / elapsed, lines_visited=visited,
    )
