"""The top-down map: track, car pose, driven path, camera footprint and the pixels drawn on the floor.

Poses are (x_m, y_m, yaw_rad) in the world frame (x east, y north). Rerun's 2D views put +y down, as in
an image, so every world point goes through `to_view`, which flips y; the map then reads as seen from
above with north up. `footprint_car` is `robot.CameraSpec.footprint_car(...)`: the floor point of each
pixel centre in the car frame (x forward, y left), (H, W, 2) metres, row 0 the far edge.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz import paths

TRACK_COLOR = (150, 150, 150)
DRIVEN_COLOR = (120, 120, 60)
PATH_COLOR = (240, 200, 40)
CAR_COLOR = (230, 70, 70)
FOOTPRINT_COLOR = (0, 190, 190)
PIXEL_LINE_RGBA = (255, 255, 255, 255)
PREDICTED_RGB = (220, 60, 220)
SENSOR_ON_RGBA = (255, 80, 80, 255)
SENSOR_OFF_RGBA = (255, 80, 80, 70)
CAR_ARROW_M = 0.08
DEFAULT_LINE_WIDTH_M = 0.025
# Negative radii are screen points in Rerun: the path stays visible at any zoom.
PATH_RADIUS_UI = -1.5
PIXEL_RADIUS_M = 0.004  # the 1 cm pixel pitch of the default camera leaves a gap between dots
PREDICTED_RADIUS_M = 0.0025
PREDICTED_MIN = 0.05  # below this a predicted pixel is not drawn (alpha < 13 of 255)


def to_view(xy: np.ndarray) -> np.ndarray:
    """World xy (..., 2) -> 2D-view coordinates (y flipped), float32."""
    out = np.asarray(xy, dtype=np.float32).copy()
    out[..., 1] *= -1.0
    return out


def car_to_world(pose: np.ndarray, points_car: np.ndarray) -> np.ndarray:
    """Car-frame points (..., 2) at poses (T, 3) -> world (T, ..., 2)."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)  # (T, 3)
    pts = np.asarray(points_car, dtype=np.float64)
    flat = pts.reshape(-1, 2)  # (K, 2)
    c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])  # (T, 1)
    x = pose[:, 0:1] + c * flat[:, 0] - s * flat[:, 1]  # (T, K)
    y = pose[:, 1:2] + s * flat[:, 0] + c * flat[:, 1]  # (T, K)
    return np.stack([x, y], axis=-1).reshape(len(pose), *pts.shape)  # (T, ..., 2)


def footprint_outline_car(footprint_car: np.ndarray) -> np.ndarray:
    """Closed outline (5, 2) of the camera's floor patch: the corner pixel centres pushed out by half a pixel."""
    f = np.asarray(footprint_car, dtype=np.float64)  # (H, W, 2)
    h, w = f.shape[:2]
    # Half a pixel step along rows and columns (zero for a one-pixel axis).
    half_r = (f[-1, 0] - f[0, 0]) / (2 * max(h - 1, 1))
    half_c = (f[0, -1] - f[0, 0]) / (2 * max(w - 1, 1))
    corners = [f[0, 0] - half_r - half_c, f[0, -1] - half_r + half_c, f[-1, -1] + half_r + half_c,
               f[-1, 0] + half_r - half_c]
    return np.array([*corners, corners[0]])  # (5, 2)


def log_track(stream: rr.RecordingStream, track_lines: list[np.ndarray],
              line_width_m: float = DEFAULT_LINE_WIDTH_M) -> None:
    """Static: the painted lines, drawn to scale (radius = half the line width)."""
    strips = [to_view(np.asarray(line, dtype=np.float64).reshape(-1, 2)) for line in track_lines]
    stream.log(paths.MAP_TRACK, rr.LineStrips2D(strips, radii=line_width_m / 2, colors=TRACK_COLOR, draw_order=0.0),
               static=True, strict=True)


def log_static_styles(stream: rr.RecordingStream, predicted: bool) -> None:
    """Static radii, colours and draw order of the per-step map entities (logged once, not per row)."""
    stream.log(paths.MAP_PATH, rr.Points2D.from_fields(radii=PATH_RADIUS_UI, colors=PATH_COLOR, draw_order=1.0),
               static=True, strict=True)
    stream.log(paths.MAP_CAR, rr.Arrows2D.from_fields(colors=CAR_COLOR, radii=-2.0, draw_order=5.0),
               static=True, strict=True)
    stream.log(paths.MAP_FOOTPRINT, rr.LineStrips2D.from_fields(colors=FOOTPRINT_COLOR, radii=-1.0, draw_order=2.0),
               static=True, strict=True)
    stream.log(paths.MAP_FOOTPRINT_PIXELS, rr.Points2D.from_fields(radii=PIXEL_RADIUS_M, draw_order=3.0),
               static=True, strict=True)
    if predicted:
        stream.log(paths.MAP_FOOTPRINT_PREDICTED,
                   rr.Points2D.from_fields(radii=PREDICTED_RADIUS_M, draw_order=4.0), static=True, strict=True)


def send_poses(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], pose: np.ndarray,
               footprint_outline: np.ndarray) -> None:
    """Per step: a path point, the car arrow and the footprint outline. `pose` (T, 3)."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
    xy = to_view(pose[:, :2])  # (T, 2)
    heading = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], axis=-1) * CAR_ARROW_M  # (T, 2)
    stream.send_columns(paths.MAP_PATH, indexes=indexes, columns=rr.Points2D.columns(positions=xy), strict=True)
    stream.send_columns(paths.MAP_CAR, indexes=indexes,
                        columns=rr.Arrows2D.columns(origins=xy, vectors=to_view(heading)), strict=True)
    outline = to_view(car_to_world(pose, footprint_outline))  # (T, 5, 2)
    stream.send_columns(paths.MAP_FOOTPRINT, indexes=indexes,
                        columns=rr.LineStrips2D.columns(strips=outline), strict=True)


def send_floor_points(stream: rr.RecordingStream, path: str, indexes: list[rr.TimeColumn],
                      points_world: np.ndarray, colors_rgba: np.ndarray, keep: np.ndarray | None = None) -> None:
    """Per step the kept ones of K points: `points_world` (T, K, 2), `colors_rgba` (T, K, 4) uint8, `keep`
    (T, K) bool (default all). A step that keeps none shows no points."""
    t, k = points_world.shape[:2]
    keep = np.ones((t, k), dtype=bool) if keep is None else np.asarray(keep, dtype=bool).reshape(t, k)
    columns = rr.Points2D.columns(positions=to_view(points_world[keep]),
                                  colors=np.asarray(colors_rgba, dtype=np.uint8)[keep])
    stream.send_columns(path, indexes=indexes, columns=columns.partition(keep.sum(axis=1)), strict=True)


def send_frame_pixels(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], pose: np.ndarray,
                      footprint_car: np.ndarray, frames: np.ndarray) -> None:
    """The line pixels of each frame (T, H, W) drawn white where they lie on the floor. Floor pixels are
    left out: the footprint outline already shows the patch, and they would be most of the file."""
    line = np.asarray(frames).reshape(len(frames), -1) > 0.5  # (T, H*W)
    points = car_to_world(pose, np.asarray(footprint_car).reshape(-1, 2))  # (T, H*W, 2)
    colors = np.broadcast_to(np.array(PIXEL_LINE_RGBA, np.uint8), (*line.shape, 4))
    send_floor_points(stream, paths.MAP_FOOTPRINT_PIXELS, indexes, points, colors, line)


def send_predicted_pixels(stream: rr.RecordingStream, indexes: list[rr.TimeColumn], next_pose: np.ndarray,
                          footprint_car: np.ndarray, predicted: np.ndarray) -> None:
    """Each prediction (T, H, W) drawn where its pixels will land from `next_pose` (T, 3): magenta, as opaque
    as the pixel is likely line; pixels below `PREDICTED_MIN` are left out (they would be invisible)."""
    p = np.clip(np.asarray(predicted, dtype=np.float32).reshape(len(predicted), -1), 0.0, 1.0)  # (T, H*W)
    rgba = np.empty((*p.shape, 4), dtype=np.uint8)
    rgba[..., :3] = PREDICTED_RGB
    rgba[..., 3] = np.rint(p * 255).astype(np.uint8)
    points = car_to_world(next_pose, np.asarray(footprint_car).reshape(-1, 2))  # (T, H*W, 2)
    send_floor_points(stream, paths.MAP_FOOTPRINT_PREDICTED, indexes, points, rgba, p >= PREDICTED_MIN)


def path_time_ranges() -> rrb.VisibleTimeRanges:
    """Per-entity override for `MAP_PATH`: every point up to the cursor, on both control timelines."""
    start = rrb.TimeRangeBoundary.infinite()
    return rrb.VisibleTimeRanges([
        rrb.VisibleTimeRange(paths.TIMELINE_STEP, start=start, end=rrb.TimeRangeBoundary.cursor_relative(seq=0)),
        rrb.VisibleTimeRange(paths.TIMELINE_SIM_TIME, start=start,
                             end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0)),
    ])


def map_view(name: str = "Map") -> rrb.Spatial2DView:
    return rrb.Spatial2DView(origin=paths.MAP, name=name, overrides={paths.MAP_PATH: path_time_ranges()})
