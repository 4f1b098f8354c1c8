"""Laps and line losses, defined once: `LineTracer-v0`'s info counts with these, and so does every episode
loop and every dataset through it (envs/episode.py).

A lap is the main line's length of progress along it, measured at the main line's nearest point (so
it keeps counting while the car drives a branch beside the main line) and kept on the strand driven
where the line crosses itself. The line is out of sight when the camera and the line sensors all read
zero; a line loss is a run of such frames.
"""

from __future__ import annotations

import numpy as np

from robot.track import Line

# A step of the main line's nearest point longer than this (the car moves < 1 cm a step) is a jump to
# another strand of the line (a self-crossing line): progress is then measured near the last point.
MAIN_JUMP_M = 0.05
MAIN_SEARCH_M = 0.3


class LapCounter:
    """Arc length advanced along a main line since `reset`, and the laps it makes.

    `update` takes the nearest point's arc length on the main line where the caller has it faster (the
    env's grid index), else `nearest_s_m` measures it.
    """

    def __init__(self, main: Line) -> None:
        v = main.vertices_m  # (K', 2)
        keep = np.r_[True, np.linalg.norm(np.diff(v, axis=0), axis=1) > 1e-12]
        self.vertices_m = v[keep]  # (K, 2) zero-length segments dropped
        self.cum_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.vertices_m, axis=0), axis=1))]  # (K,)
        self.period_m = main.length_m if main.closed else 0.0  # 0: open, progress does not wrap
        self.progress_m = 0.0
        self._s_m = 0.0

    @property
    def laps(self) -> int:
        """Completed laps: whole main-line lengths of progress; 0 on an open main line."""
        return int(self.progress_m // self.period_m) if self.period_m and self.progress_m > 0 else 0

    def reset(self, main_s_m: float) -> None:
        """Start counting from the main line's point at arc length `main_s_m`."""
        self.progress_m = 0.0
        self._s_m = main_s_m

    def update(self, x_m: float, y_m: float, main_s_m: float) -> float:
        """Advance to the car at (x_m, y_m), whose nearest main-line point is at `main_s_m`; returns the
        progress of this step (m, negative backwards)."""
        period = self.period_m
        step_m = main_s_m - self._s_m
        if period:  # the short way round across the seam
            step_m = (step_m + period / 2) % period - period / 2
        if abs(step_m) > MAIN_JUMP_M:
            # The nearest point jumped to another strand (a crossing): stay on the strand driven.
            main_s_m = self._s_near(x_m, y_m, self._s_m)
            step_m = main_s_m - self._s_m
            if period:
                step_m = (step_m + period / 2) % period - period / 2
        self._s_m = main_s_m
        self.progress_m += step_m
        return step_m

    def nearest_s_m(self, x_m: float, y_m: float) -> float:
        """Arc length of the main line's point nearest (x_m, y_m)."""
        return self._nearest(x_m, y_m, np.arange(len(self.vertices_m) - 1))

    def _s_near(self, x_m: float, y_m: float, s_m: float) -> float:
        """Arc length of the main line's point nearest (x_m, y_m) within MAIN_SEARCH_M of arc length `s_m`."""
        cum = self.cum_m
        rel_s = cum[:-1] - s_m  # (K-1,) segment starts relative to s_m
        if self.period_m:
            rel_s = (rel_s + self.period_m / 2) % self.period_m - self.period_m / 2
        seg = np.flatnonzero(np.abs(rel_s) <= MAIN_SEARCH_M + np.diff(cum))
        return self._nearest(x_m, y_m, seg) if len(seg) else s_m

    def _nearest(self, x_m: float, y_m: float, seg: np.ndarray) -> float:
        v, cum = self.vertices_m, self.cum_m
        a, d = v[seg], v[seg + 1] - v[seg]  # (P, 2)
        rel = np.array((x_m, y_m)) - a
        u = np.clip(np.einsum("ij,ij->i", rel, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        dist2 = np.einsum("ij,ij->i", rel - u[:, None] * d, rel - u[:, None] * d)
        i = int(np.argmin(dist2))
        return float(cum[seg[i]] + u[i] * (cum[seg[i] + 1] - cum[seg[i]]))


class LostLine:
    """How many control steps in a row the line has been out of sight (camera and line sensors all zero)."""

    def __init__(self, image_shape: tuple[int, int], sensor_count: int) -> None:
        # Comparing bytes costs a tenth of ndarray.any() on arrays this small (the env asks every step).
        self._blank_image = bytes(int(np.prod(image_shape)))
        self._blank_sensors = bytes(sensor_count)
        self.steps = 0

    def reset(self) -> None:
        """A new drive: the line counts as in sight at its first frame."""
        self.steps = 0

    def update(self, image: np.ndarray, line_sensors: np.ndarray) -> int:
        """Count the frame (uint8 camera image and line sensors); returns the steps out of sight so far."""
        if image.tobytes() != self._blank_image or line_sensors.tobytes() != self._blank_sensors:
            self.steps = 0
        else:
            self.steps += 1
        return self.steps
