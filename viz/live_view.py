"""The closed loop in Rerun: camera frame, prediction and their overlay, the map with the car, its path, the
camera footprint and the predicted pixels on the floor, wheel velocities, attention, running errors of the
model and of copy-last-frame, and (every few steps) each layer's GU representations.

`LiveLogger.log_step` only appends to buffers; every `flush_every` steps one `send_columns` per stream sends
them, on the `step` and `sim_time` timelines. A per-step `rr.log` of the same data would cost several
milliseconds per step on a small CPU, far over the loop's budget.

Alignment: at step k the caller passes frame i_k and the prediction of i_{k+1} made after seeing i_k and
u_k. The logger keeps that prediction, so at step k + 1 it shows i_{k+1} next to the prediction of it and
their overlay, and scores both the model and copy-last-frame (i_k as the guess for i_{k+1}).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz import images, map_view, paths
from viz.blueprints import representation_tensor_views, unit_colors

TENSOR_DIMS = ("unit", "channel", "height", "width")
REPRESENTATION_RANGE = (-1.0, 1.0)  # ConvLSTM outputs o * tanh(c)


@dataclass(frozen=True)
class LiveLogConfig:
    flush_every: int = 100
    """Steps buffered before they are sent (and at `close`); the viewer lags by at most this many steps."""
    representation_every: int = 100
    """Log the GU representations every this many steps (0: never). Rerun 0.41 cannot batch Tensors: each
    costs 1-2 ms, so every step would take the loop's whole budget; at 1000 steps/s this is still 10 Hz."""
    error_window: int = 50
    """Steps in the running mean of the pixel errors (50 steps = 1 s at dt = 0.02 s)."""
    threshold: float = 0.5
    """A predicted pixel counts as line at or above this probability (overlay only)."""

    def __post_init__(self) -> None:
        for name in ("flush_every", "error_window"):
            if getattr(self, name) < 1:
                raise ValueError(f"LiveLogConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.representation_every < 0:
            raise ValueError(f"LiveLogConfig.representation_every must be >= 0, got {self.representation_every}")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"LiveLogConfig.threshold must be in (0, 1), got {self.threshold}")


class _Buffer:
    """Rows of one stream since the last flush: step, sim time and any number of aligned values."""

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.times: list[float] = []
        self.values: list[tuple] = []

    def append(self, step: int, time_s: float, *values: object) -> None:
        self.steps.append(step)
        self.times.append(time_s)
        self.values.append(values)

    def take(self) -> tuple[list[rr.TimeColumn], list[np.ndarray]] | None:
        """Index columns and one stacked array per value; None if empty. Empties the buffer."""
        if not self.steps:
            return None
        indexes = paths.control_indexes(self.steps, self.times)
        columns = [np.stack(column) for column in zip(*self.values)]
        self.steps, self.times, self.values = [], [], []
        return indexes, columns


class LiveLogger:
    """Buffers the closed loop's per-step arrays for `stream` (None: logs nothing). Call `close` at the end."""

    def __init__(
        self,
        stream: rr.RecordingStream | None,
        *,
        num_layers: int,
        num_units: int,
        footprint_car: np.ndarray,
        track_lines: Sequence[np.ndarray] = (),
        line_width_m: float = map_view.DEFAULT_LINE_WIDTH_M,
        config: LiveLogConfig = LiveLogConfig(),
    ) -> None:
        footprint_car = np.asarray(footprint_car, dtype=np.float64)
        if footprint_car.ndim != 3 or footprint_car.shape[2] != 2:
            raise ValueError(f"LiveLogger: footprint_car must be (H, W, 2), got {footprint_car.shape}")
        self.stream = stream
        self.num_layers = num_layers
        self.num_units = num_units
        self.config = config
        self.image_shape = footprint_car.shape[:2]
        self._footprint = footprint_car.reshape(-1, 2)  # (H*W, 2)
        self._outline = map_view.footprint_outline_car(footprint_car)  # (5, 2)
        self._step = _Buffer()  # frame, pose, wheel velocity
        self._command = _Buffer()
        self._predicted_next = _Buffer()  # prediction, pose it will be seen from
        self._scored = _Buffer()  # frame, its prediction, the frame before
        self._attention = _Buffer()  # one (N,) per layer
        self._last_frame: np.ndarray | None = None
        self._last_prediction: np.ndarray | None = None
        self._error_history = np.zeros((0, 2))  # the last error_window - 1 (model, copy-last) errors
        self.running_errors: tuple[float, float] | None = None
        """(model, copy-last-frame) running mean absolute pixel error at the latest scored step, as of the
        latest flush."""
        if stream is not None:
            self._log_static(list(track_lines), line_width_m)

    def wants_representations(self, step: int) -> bool:
        """Whether `log_step(step, ...)` would log representations: convert them to numpy only then."""
        every = self.config.representation_every
        return self.stream is not None and every > 0 and step % every == 0

    def log_step(
        self,
        step: int,
        sim_time_s: float,
        frame: np.ndarray,
        pose: np.ndarray,
        wheel_velocity: np.ndarray,
        predicted_next: np.ndarray | None = None,
        attention: Sequence[np.ndarray] | None = None,
        command: np.ndarray | None = None,
        next_pose: np.ndarray | None = None,
        representations: Sequence[np.ndarray] | None = None,
    ) -> None:
        """Step k: frame i_k (H, W) {0, 1}; pose (3,) x_m, y_m, yaw_rad; wheel_velocity (2,) rad/s measured;
        predicted_next (H, W) probabilities for i_{k+1}; attention: per layer (N,); command (2,) u_k rad/s;
        next_pose: the pose estimate at k + 1, where predicted_next's pixels are drawn on the floor (default:
        `pose`); representations: per layer (N, C, h, w), used when `wants_representations(step)`.
        """
        if self.stream is None:
            return
        # Everything buffered is a copy: a loop that refills one observation array each step must not
        # rewrite the rows waiting for the next flush.
        step, time_s = int(step), float(sim_time_s)
        frame = np.array(images.squeeze_channel(frame, "frame", 2))
        if frame.shape != self.image_shape:
            raise ValueError(f"LiveLogger.log_step: frame must be {self.image_shape}, got {frame.shape}")
        pose = np.array(pose, dtype=np.float64)
        self._step.append(step, time_s, frame, pose, np.array(wheel_velocity, dtype=np.float64))
        if command is not None:
            self._command.append(step, time_s, np.array(command, dtype=np.float64))
        if attention is not None:
            if len(attention) != self.num_layers:
                raise ValueError(f"LiveLogger.log_step: attention needs {self.num_layers} layers, got {len(attention)}")
            self._attention.append(step, time_s, *(np.array(a, dtype=np.float64) for a in attention))
        if self._last_prediction is not None and self._last_frame is not None:
            self._scored.append(step, time_s, frame, self._last_prediction, self._last_frame)
        if predicted_next is not None:
            predicted_next = images.squeeze_channel(predicted_next, "predicted_next", 2).astype(np.float32)
            self._predicted_next.append(step, time_s, predicted_next, pose if next_pose is None else
                                        np.array(next_pose, dtype=np.float64))
        self._last_prediction = predicted_next
        self._last_frame = frame
        if representations is not None and self.wants_representations(step):
            self._log_representations(step, time_s, representations)
        if len(self._step.steps) >= self.config.flush_every:
            self.flush()

    def flush(self) -> None:
        """Send everything buffered (one `send_columns` per stream)."""
        if self.stream is None:
            return
        self._send_steps()
        self._send_commands()
        self._send_predicted_next()
        self._send_scored()
        self._send_attention()

    def close(self) -> None:
        self.flush()

    # --- per step -----------------------------------------------------------------------------------
    def _log_representations(self, step: int, time_s: float, representations: Sequence[np.ndarray]) -> None:
        indexes = paths.control_indexes([step], [time_s])
        for layer, value in enumerate(representations):
            data = rr.encodings.TensorData(array=np.asarray(value, dtype=np.float32), dim_names=TENSOR_DIMS)
            self.stream.send_columns(paths.representation_path(layer), indexes=indexes,
                                     columns=rr.Tensor.columns(data=data, value_range=[REPRESENTATION_RANGE]),
                                     strict=True)

    # --- flushing, one helper per stream ------------------------------------------------------------
    def _send_steps(self) -> None:
        taken = self._step.take()
        if taken is None:
            return
        indexes, (frames, pose, wheels) = taken
        images.send_images(self.stream, paths.CAMERA_FRAME, indexes, images.to_gray_u8(frames))
        map_view.send_poses(self.stream, indexes, pose, self._outline)
        map_view.send_frame_pixels(self.stream, indexes, pose, self._footprint, frames)
        self.stream.send_columns(paths.WHEEL_VELOCITY, indexes=indexes, columns=rr.Scalars.columns(scalars=wheels),
                                 strict=True)

    def _send_commands(self) -> None:
        taken = self._command.take()
        if taken is not None:
            indexes, (command,) = taken
            self.stream.send_columns(paths.WHEEL_COMMAND, indexes=indexes, columns=rr.Scalars.columns(scalars=command),
                                     strict=True)

    def _send_predicted_next(self) -> None:
        taken = self._predicted_next.take()
        if taken is None:
            return
        indexes, (predicted, next_pose) = taken
        images.send_images(self.stream, paths.CAMERA_PREDICTED_NEXT, indexes, images.to_gray_u8(predicted))
        map_view.send_predicted_pixels(self.stream, indexes, next_pose, self._footprint, predicted)

    def _send_scored(self) -> None:
        taken = self._scored.take()
        if taken is None:
            return
        indexes, (frames, predicted, previous) = taken
        images.send_images(self.stream, paths.CAMERA_PREDICTED, indexes, images.to_gray_u8(predicted))
        images.send_images(self.stream, paths.CAMERA_DIFF, indexes,
                           images.diff_overlay(frames, predicted, self.config.threshold))
        f = frames.astype(np.float32)
        errors = np.stack([np.abs(f - predicted).mean(axis=(1, 2)), np.abs(f - previous).mean(axis=(1, 2))],
                          axis=1)  # (n, 2) model, copy-last
        running = self._running_means(errors)
        self.running_errors = (float(running[-1, 0]), float(running[-1, 1]))
        self.stream.send_columns(paths.ERROR_RUNNING, indexes=indexes, columns=rr.Scalars.columns(scalars=running),
                                 strict=True)

    def _running_means(self, errors: np.ndarray) -> np.ndarray:
        """Mean of each step's error and the error_window - 1 before it (fewer at the start). (n, 2)"""
        window = self.config.error_window
        full = np.concatenate([self._error_history, errors])  # (m + n, 2)
        total = np.concatenate([np.zeros((1, 2)), np.cumsum(full, axis=0)])  # (m + n + 1, 2)
        end = np.arange(len(self._error_history), len(full)) + 1  # (n,)
        start = np.maximum(end - window, 0)
        self._error_history = full[max(len(full) - (window - 1), 0):] if window > 1 else full[:0]
        return (total[end] - total[start]) / (end - start)[:, None]

    def _send_attention(self) -> None:
        taken = self._attention.take()
        if taken is None:
            return
        indexes, per_layer = taken
        for layer, weights in enumerate(per_layer):  # (n, N) each
            self.stream.send_columns(paths.attention_path(layer), indexes=indexes,
                                     columns=rr.Scalars.columns(scalars=weights), strict=True)

    def _log_static(self, track_lines: list[np.ndarray], line_width_m: float) -> None:
        h, w = self.image_shape
        for path in (paths.CAMERA_FRAME, paths.CAMERA_PREDICTED, paths.CAMERA_PREDICTED_NEXT):
            images.log_image_format(self.stream, path, h, w, rgb=False)
        images.log_image_format(self.stream, paths.CAMERA_DIFF, h, w, rgb=True)
        if track_lines:
            map_view.log_track(self.stream, track_lines, line_width_m)
        map_view.log_static_styles(self.stream, predicted=True)
        log = self.stream.log
        log(paths.WHEEL_VELOCITY, rr.SeriesLines(names=["left measured", "right measured"],
                                                 colors=[(230, 90, 90), (90, 140, 230)]), static=True, strict=True)
        log(paths.WHEEL_COMMAND, rr.SeriesLines(names=["left command", "right command"],
                                                colors=[(255, 170, 170), (170, 200, 255)]), static=True, strict=True)
        log(paths.ERROR_RUNNING, rr.SeriesLines(names=["model", "copy last frame"],
                                                colors=[(230, 159, 0), (150, 150, 150)]), static=True, strict=True)
        colors = unit_colors(self.num_units)
        for layer in range(self.num_layers):
            log(paths.attention_path(layer), rr.SeriesLines(names=[f"L{layer} unit {d}" for d in range(self.num_units)],
                                                            colors=colors), static=True, strict=True)


def live_blueprint(num_layers: int, num_units: int, plot_window_steps: int = 500, dt_s: float = 0.02) -> rrb.Blueprint:
    """Camera images (a 2 x 2 grid, so that their titles fit) and plots (the last `plot_window_steps` steps of
    `dt_s` seconds) on the left; the map and every layer's GU representations on the right. Opens at the
    latest step; the side panels start collapsed, so that the views get the window's width."""
    window = [
        rrb.VisibleTimeRange(paths.TIMELINE_STEP, start=rrb.TimeRangeBoundary.cursor_relative(seq=-plot_window_steps),
                             end=rrb.TimeRangeBoundary.cursor_relative(seq=0)),
        rrb.VisibleTimeRange(paths.TIMELINE_SIM_TIME,
                             start=rrb.TimeRangeBoundary.cursor_relative(seconds=-dt_s * plot_window_steps),
                             end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0)),
    ]
    camera = rrb.Grid(
        rrb.Spatial2DView(origin=paths.CAMERA_FRAME, name="Frame i_k"),
        rrb.Spatial2DView(origin=paths.CAMERA_PREDICTED, name="Its prediction"),
        rrb.Spatial2DView(origin=paths.CAMERA_DIFF, name="Diff: white hit, orange miss, blue false alarm"),
        rrb.Spatial2DView(origin=paths.CAMERA_PREDICTED_NEXT, name="Predicted i_k+1"),
        grid_columns=2,
    )
    plots = rrb.Vertical(
        camera,
        rrb.TimeSeriesView(origin=paths.WHEELS, name="Wheel velocity (rad/s)", time_ranges=window),
        rrb.TimeSeriesView(origin=paths.ERROR_RUNNING, name="Running pixel error", time_ranges=window),
        *([rrb.Horizontal(*[rrb.TimeSeriesView(origin=paths.attention_path(layer), name=f"L{layer} attention",
                                               time_ranges=window) for layer in range(num_layers)])]
          if num_layers else []),
        row_shares=[3, 1, 1, 1] if num_layers else [3, 1, 1],
    )
    right = [map_view.map_view()]
    if num_layers:
        right.append(rrb.Vertical(*[
            rrb.Horizontal(*representation_tensor_views(paths.representation_path(layer), layer, num_units, "R"))
            for layer in range(num_layers)
        ]))
    return rrb.Blueprint(
        rrb.Horizontal(plots, rrb.Vertical(*right, row_shares=[1, 1][:len(right)]), column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=paths.TIMELINE_STEP, play_state="following", state="collapsed"),
    )
