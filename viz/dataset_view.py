"""One recorded episode in Rerun: camera frames, line sensors, wheel velocities, labels and the map.

The caller (the dataset CLI) reads the episode from its store and passes plain arrays; everything is
sent with `send_columns`, one call per stream, on the `step` and `sim_time` timelines.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz import images, map_view, paths

SENSOR_NAMES = ("left", "centre", "right")
SENSOR_COLORS = ((230, 159, 0), (240, 240, 240), (86, 180, 233))
WHEEL_NAMES = ("left", "right")
MEASURED_COLORS = ((230, 90, 90), (90, 140, 230))
COMMAND_COLORS = ((255, 170, 170), (170, 200, 255))


def log_episode(
    stream: rr.RecordingStream | None,
    *,
    frames: np.ndarray,
    line_sensors: np.ndarray,
    wheel_velocity: np.ndarray,
    actions: np.ndarray,
    pose: np.ndarray,
    timestamps: np.ndarray,
    track_lines: Sequence[np.ndarray],
    footprint_car: np.ndarray,
    labels: Mapping[str, np.ndarray] | None = None,
    sensors_car: np.ndarray | None = None,
    steps: np.ndarray | None = None,
    line_width_m: float = map_view.DEFAULT_LINE_WIDTH_M,
) -> None:
    """Log an episode of T steps.

    frames (T, H, W) {0, 1}; line_sensors (T, 3) {0, 1}; wheel_velocity and actions (T, 2) rad/s
    (measured, commanded); pose (T, 3) x_m, y_m, yaw_rad; timestamps (T,) seconds; track_lines: (K, 2)
    world polylines in metres (closed lines with their first point repeated); footprint_car (H, W, 2);
    labels: key -> (T,) numbers or booleans; sensors_car (3, 2) car-frame sensor points, to draw them on
    the map; steps (T,) the step numbers (default 0..T-1).
    """
    if stream is None:
        return
    frames = images.squeeze_channel(frames, "frames", 3)
    t, h, w = frames.shape
    per_step = {"line_sensors": (line_sensors, (t, 3)), "wheel_velocity": (wheel_velocity, (t, 2)),
                "actions": (actions, (t, 2)), "pose": (pose, (t, 3)), "timestamps": (timestamps, (t,)),
                "footprint_car": (footprint_car, (h, w, 2))}
    for name, (value, shape) in per_step.items():
        if np.shape(value) != shape:
            raise ValueError(f"log_episode: {name} must have shape {shape} for {t} frames of {h}x{w}, "
                             f"got {np.shape(value)}")
    for key, value in (labels or {}).items():
        if len(value) != t:
            raise ValueError(f"log_episode: label {key!r} has {len(value)} steps, frames have {t}")
    steps = np.arange(t) if steps is None else np.asarray(steps, dtype=np.int64)
    indexes = paths.control_indexes(steps, timestamps)

    _log_static(stream, h, w, track_lines, np.asarray(pose), line_width_m, sensors_car is not None)
    _log_camera(stream, indexes, frames)
    _log_signals(stream, indexes, line_sensors, wheel_velocity, actions)
    _log_labels(stream, indexes, labels or {})
    _log_map(stream, indexes, frames, np.asarray(pose, dtype=np.float64), np.asarray(footprint_car), line_sensors,
             sensors_car)


def _log_static(stream: rr.RecordingStream, h: int, w: int, track_lines: Sequence[np.ndarray], pose: np.ndarray,
                line_width_m: float, sensors: bool) -> None:
    images.log_image_format(stream, paths.CAMERA_FRAME, h, w, rgb=False)
    stream.log(paths.LINE_SENSORS, rr.SeriesLines(names=SENSOR_NAMES, colors=SENSOR_COLORS), static=True, strict=True)
    stream.log(paths.WHEEL_VELOCITY, rr.SeriesLines(names=[f"{n} measured" for n in WHEEL_NAMES],
                                                    colors=MEASURED_COLORS), static=True, strict=True)
    stream.log(paths.WHEEL_COMMAND, rr.SeriesLines(names=[f"{n} command" for n in WHEEL_NAMES],
                                                   colors=COMMAND_COLORS), static=True, strict=True)
    map_view.log_track(stream, list(track_lines), line_width_m)
    map_view.log_static_styles(stream, predicted=False)
    stream.log(paths.MAP_DRIVEN, rr.LineStrips2D([map_view.to_view(pose[:, :2])], radii=-1.0,
                                                 colors=map_view.DRIVEN_COLOR, draw_order=0.5), static=True,
               strict=True)
    if sensors:
        stream.log(paths.MAP_SENSORS, rr.Points2D.from_fields(radii=0.003, draw_order=4.0), static=True, strict=True)


def _log_camera(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], frames: np.ndarray) -> None:
    images.send_images(stream, paths.CAMERA_FRAME, indexes, images.to_gray_u8(frames))


def _log_signals(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], line_sensors: np.ndarray,
                 wheel_velocity: np.ndarray, actions: np.ndarray) -> None:
    for path, values in ((paths.LINE_SENSORS, line_sensors), (paths.WHEEL_VELOCITY, wheel_velocity),
                         (paths.WHEEL_COMMAND, actions)):
        stream.send_columns(path, indexes=indexes,
                            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)), strict=True)


def _log_labels(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], labels: Mapping[str, np.ndarray]) -> None:
    for key, values in labels.items():
        stream.log(paths.label_path(key), rr.SeriesLines(names=key), static=True, strict=True)
        stream.send_columns(paths.label_path(key), indexes=indexes,
                            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)), strict=True)


def _log_map(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], frames: np.ndarray, pose: np.ndarray,
             footprint_car: np.ndarray, line_sensors: np.ndarray, sensors_car: np.ndarray | None) -> None:
    map_view.send_poses(stream, indexes, pose, map_view.footprint_outline_car(footprint_car))
    map_view.send_frame_pixels(stream, indexes, pose, footprint_car, frames)
    if sensors_car is not None:
        lit = np.asarray(line_sensors).reshape(len(pose), 3, 1) > 0.5  # (T, 3, 1)
        on, off = np.array(map_view.SENSOR_ON_RGBA, np.uint8), np.array(map_view.SENSOR_OFF_RGBA, np.uint8)
        colors = np.where(lit, on, off)  # (T, 3, 4)
        map_view.send_floor_points(stream, paths.MAP_SENSORS, indexes,
                                   map_view.car_to_world(pose, np.asarray(sensors_car).reshape(3, 2)), colors)


def dataset_blueprint(with_labels: bool = True) -> rrb.Blueprint:
    """Camera, sensor and wheel plots on the left, the map on the right; playback on `step`."""
    left = [
        rrb.Spatial2DView(origin=paths.CAMERA_FRAME, name="Camera (line = white)"),
        rrb.TimeSeriesView(origin=paths.LINE_SENSORS, name="Line sensors"),
        rrb.TimeSeriesView(origin=paths.WHEELS, name="Wheel velocity (rad/s)"),
    ]
    if with_labels:
        left.append(rrb.TimeSeriesView(origin=paths.LABELS, name="Labels"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*left, row_shares=[2] + [1] * (len(left) - 1)),
            map_view.map_view(),
            column_shares=[1, 2],
        ),
        rrb.TimePanel(timeline=paths.TIMELINE_STEP),
    )
