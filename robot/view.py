"""What the car's camera and line sensors read of a floor at given planar poses, and which marks they see.

The camera is a function of the pose and the floor, so the frame a drive would have shown on another
floor (a cue-delay twin: the same track with every mark on the other side) is the drive's pose read
through that floor's raster. `FloorView` reads a track's raster and its mark-id raster with the probe
geometry the `Simulator` uses (`robot.probe`): at the pose of an `Observation`, `FloorView(track).camera`
is that observation's image to the bit when the simulator drove on `track`.

`mark_facts` turns a drive's poses into the per-frame mark facts a recorder stores: which mark is in
view, its role, pair, side and delay, its pixel mask, where each appearance of a mark starts, and each
mark's first-appearance step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.marks import NO_MARK, Mark
from robot.probe import FloorProbe, probe_points_car
from robot.sim import SimConfig
from robot.track import Track, rasterize, rasterize_mark_ids


class FloorView:
    """The camera's and line sensors' reading of `track`'s floor (lines and marks) at planar poses.

    Poses are the car frame's (x_m, y_m, yaw_rad), the axle midpoint, as `Simulator.pose` and
    `Observation.pose` give them; `config` supplies the camera, sensors, car and raster resolution
    (default `SimConfig()`, the simulator's own).
    """

    def __init__(self, track: Track, config: SimConfig | None = None) -> None:
        self.track = track
        self.config = config or SimConfig()
        cfg = self.config
        self.raster = rasterize(track, cfg.raster_res_m)
        self.mark_ids = rasterize_mark_ids(track, cfg.raster_res_m)  # (NY, NX) int16, -1 none
        points = probe_points_car(cfg.camera, cfg.line_sensors, cfg.car)
        origin, res = self.raster.origin_m, self.raster.res_m
        self._floor = FloorProbe(self.raster.cells, origin, res, points)
        self._ids = FloorProbe(self.mark_ids, origin, res, points)
        self.image_shape = (cfg.camera.rows, cfg.camera.cols)
        self._pixels = cfg.camera.rows * cfg.camera.cols

    # --- one pose -----------------------------------------------------------------------------------
    def camera(self, pose: np.ndarray) -> np.ndarray:
        """(H, W) uint8 {0, 1}: the camera frame at `pose` (row 0 the far edge, column 0 the car's left)."""
        x, y, yaw = (float(v) for v in pose)
        return self._floor.read(x, y, yaw)[: self._pixels].reshape(self.image_shape)

    def line_sensors(self, pose: np.ndarray) -> np.ndarray:
        """(3,) uint8: the left, centre and right line sensors at `pose`."""
        x, y, yaw = (float(v) for v in pose)
        return self._floor.read(x, y, yaw)[self._pixels:]

    def mark_image(self, pose: np.ndarray) -> np.ndarray:
        """(H, W) int16: the mark (index in `track.marks`) each camera pixel sees at `pose`, -1 none."""
        x, y, yaw = (float(v) for v in pose)
        return self._ids.read(x, y, yaw)[: self._pixels].reshape(self.image_shape)

    def sensor_marks(self, pose: np.ndarray) -> np.ndarray:
        """(3,) int16: the mark under each line sensor at `pose`, -1 none (a placed mark never is)."""
        x, y, yaw = (float(v) for v in pose)
        return self._ids.read(x, y, yaw)[self._pixels:]

    # --- a drive ------------------------------------------------------------------------------------
    def camera_frames(self, poses: np.ndarray) -> np.ndarray:
        """(T, H, W) uint8: `camera` at each of (T, 3) poses."""
        return self._floor.read_poses(poses)[:, : self._pixels].reshape(-1, *self.image_shape)

    def line_sensor_readings(self, poses: np.ndarray) -> np.ndarray:
        """(T, 3) uint8: `line_sensors` at each of (T, 3) poses."""
        return self._floor.read_poses(poses)[:, self._pixels:]

    def mark_images(self, poses: np.ndarray) -> np.ndarray:
        """(T, H, W) int16: `mark_image` at each of (T, 3) poses."""
        return self._ids.read_poses(poses)[:, : self._pixels].reshape(-1, *self.image_shape)

    def sensor_mark_readings(self, poses: np.ndarray) -> np.ndarray:
        """(T, 3) int16: `sensor_marks` at each of (T, 3) poses."""
        return self._ids.read_poses(poses)[:, self._pixels:]


@dataclass(frozen=True)
class MarkFacts:
    """Per-frame facts about the marks a drive's camera saw (T frames, M marks of the track).

    A mark is in view at a frame when at least one camera pixel sees it. An *appearance* is a run of
    consecutive frames with the mark in view; it starts at its *onset*. Where two marks are in view at
    once (a short delay's cue is still in view when its probe appears), the frame's mark is the one whose
    appearance started last (the newer one; on a tie the higher id): the per-frame fields describe it,
    `images` holds every mark's pixels.
    """

    images: np.ndarray  # (T, H, W) int16: the mark each pixel sees, -1 none
    pixels: np.ndarray  # (T, M) int32: pixels of each mark in view
    mark: np.ndarray  # (T,) int16: the frame's mark, -1 none
    role: np.ndarray  # (T,) int8: its role's index in robot.marks.MARK_ROLES (0 cue, 1 probe), -1 none
    pair: np.ndarray  # (T,) int16: its pair, -1 none
    side: np.ndarray  # (T,) int8: its side (+1 left, -1 right), 0 none
    delay_steps: np.ndarray  # (T,) int16: its pair's nominal delay in control steps, -1 none
    onset: np.ndarray  # (T,) bool: the frame's mark appears here (not in view the frame before; never frame 0)
    first_step: np.ndarray  # (M,) int64: the first frame each mark is in view (0: already at the start), -1 never

    @property
    def mask(self) -> np.ndarray:
        """(T, H, W) bool: the pixels of the frame's mark."""
        return (self.images == self.mark[:, None, None]) & (self.mark[:, None, None] >= 0)

    def appearances(self) -> list[tuple[int, int, int]]:
        """(mark, onset frame, last frame) of every appearance of every mark, in order of onset. An
        appearance already under way at frame 0 starts there."""
        in_view = self.pixels > 0  # (T, M)
        padded = np.concatenate([np.zeros((1, in_view.shape[1]), bool), in_view, np.zeros((1, in_view.shape[1]), bool)])
        edges = np.diff(padded.astype(np.int8), axis=0)  # (T+1, M): +1 onset, -1 one past the end
        out = []
        for m in range(in_view.shape[1]):
            starts, ends = np.flatnonzero(edges[:, m] == 1), np.flatnonzero(edges[:, m] == -1)
            out += [(m, int(a), int(b) - 1) for a, b in zip(starts, ends)]
        return sorted(out, key=lambda a: (a[1], a[0]))


def mark_facts(view: FloorView, poses: np.ndarray) -> MarkFacts:
    """The `MarkFacts` of a drive through the poses (T, 3) (`Observation.pose` of each frame) on
    `view.track`'s floor."""
    marks: tuple[Mark, ...] = view.track.marks
    images = view.mark_images(poses)  # (T, H, W)
    t_count, m_count = len(images), len(marks)
    flat = images.reshape(t_count, -1).astype(np.int64) + 1  # (T, H*W), 0 = no mark
    counts = np.bincount((np.arange(t_count)[:, None] * (m_count + 1) + flat).ravel(),
                         minlength=t_count * (m_count + 1)).reshape(t_count, m_count + 1)
    pixels = counts[:, 1:].astype(np.int32)  # (T, M)
    in_view = pixels > 0
    steps = np.arange(t_count)
    before = np.concatenate([np.zeros((1, m_count), bool), in_view[:-1]], axis=0)  # (T, M) in view a frame earlier
    started = in_view & ~before
    # For each (frame, mark) in view, the frame its appearance started at; the frame's mark is the one
    # that started last, the higher id on a tie.
    run_start = np.maximum.accumulate(np.where(started, steps[:, None], -1), axis=0)  # (T, M)
    key = np.where(in_view, run_start * (m_count + 1) + np.arange(m_count)[None, :], -1)  # (T, M)
    has = in_view.any(axis=1)  # (T,)
    mark = np.where(has, key.argmax(axis=1), NO_MARK) if m_count else np.full(t_count, NO_MARK)
    idx = np.where(has, mark, 0)  # (T,) a valid index where there is no mark, masked below

    def per_frame(per_mark: list, none: int, dtype) -> np.ndarray:
        values = np.asarray(per_mark + [none])  # the last entry stands for "no mark"
        return values[np.where(has, idx, m_count)].astype(dtype)

    return MarkFacts(
        images=images, pixels=pixels, mark=mark.astype(np.int16),
        role=per_frame([m.role_index for m in marks], NO_MARK, np.int8),
        pair=per_frame([m.pair for m in marks], NO_MARK, np.int16),
        side=per_frame([m.side for m in marks], 0, np.int8),
        delay_steps=per_frame([m.delay_steps for m in marks], NO_MARK, np.int16),
        onset=has & (steps > 0) & (started[steps, idx] if m_count else False),
        first_step=np.where(in_view.any(axis=0), in_view.argmax(axis=0), -1).astype(np.int64),
    )
