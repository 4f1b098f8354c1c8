"""The car's sensing as a lookup: car-frame probe points (camera pixel centres, then line sensors) moved by
the planar pose into a floor grid. One implementation shared by `Simulator` (the floor it drives on) and
`robot.view.FloorView` (any floor read at given poses: a twin's raster, the mark-id raster), so a frame read
either way is the same to the bit.

The car stands level on a flat floor, so where each pixel ray and each sensor meets the floor is fixed in
the car frame (`CameraSpec.footprint_car`) and only the planar pose moves it. The camera agreement test
(tests/robot/test_sensors.py) checks this against PyBullet's full 3D render of the same pose.
"""

from __future__ import annotations

import math

import numpy as np

from robot.car import CarSpec
from robot.sensors import CameraSpec, LineSensorSpec


def probe_points_car(camera: CameraSpec, line_sensors: LineSensorSpec, car: CarSpec) -> np.ndarray:
    """(2, H*W + 3) car-frame xy of every camera pixel centre's floor point (row-major, row 0 the far
    edge) and then the left, centre and right line sensors."""
    foot = camera.footprint_car(camera.mount_m[2] + car.wheel_radius_m).reshape(-1, 2).T  # (2, H*W)
    return np.concatenate([foot, line_sensors.points_car().T], axis=1)  # (2, H*W+3)


class FloorProbe:
    """Reads a grid laid over the floor (`grid[iy, ix]` covers x in [x0 + ix*res, x0 + (ix+1)*res), y
    likewise) at car-frame probe points moved by a planar pose. Past the grid's edge a point reads the
    nearest border cell (the border of a track raster is floor, of a mark-id raster no mark)."""

    def __init__(self, grid: np.ndarray, origin_m: tuple[float, float], res_m: float, points_car: np.ndarray) -> None:
        grid = np.asarray(grid)
        if grid.ndim != 2:
            raise ValueError(f"FloorProbe: grid must be (NY, NX), got shape {grid.shape}")
        points = np.asarray(points_car, dtype=np.float64)
        self.origin_m = (float(origin_m[0]), float(origin_m[1]))
        self.res_m = float(res_m)
        # Car-frame points in grid cells as complex numbers: rotating by yaw and moving to the pose is
        # z * e^(i yaw) + t, two elementwise operations. (A 2x3 @ 3xK matmul goes through BLAS, whose
        # buffers push the physics engine's data out of the cache: the next physics step ran 7% slower.)
        self._probe = (points[0] + 1j * points[1]) / self.res_m  # (K,) complex
        reach = float(np.hypot(*points).max()) + 0.01
        (ox, oy) = self.origin_m
        sx, sy = grid.shape[1] * self.res_m, grid.shape[0] * self.res_m
        # Poses inside this box keep every probe point on the grid (no clamping needed).
        self._safe_box = (ox + reach, ox + sx - reach, oy + reach, oy + sy - reach)
        self._cell_max = (grid.shape[1] - 1, grid.shape[0] - 1)
        # bool grids are read as uint8 (what the camera returns); others keep their dtype.
        self._flat = (grid.astype(np.uint8) if grid.dtype == bool else grid).ravel()
        self._row_stride = int(grid.shape[1])

    def read(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(K,) the grid's values under the probe points (camera pixels, then sensors) at pose (x, y, yaw)."""
        ox, oy = self.origin_m
        inv = 1.0 / self.res_m
        z = self._probe * complex(math.cos(yaw), math.sin(yaw))  # (K,) rotated, in cells
        z += complex((x - ox) * inv, (y - oy) * inv)
        i, j = z.real.astype(np.intp), z.imag.astype(np.intp)  # (K,) column, row (truncation = floor here)
        x0, x1, y0, y1 = self._safe_box
        if not (x0 < x < x1 and y0 < y < y1):
            # Near or past the grid's edge: clamp to the border cells.
            np.clip(i, 0, self._cell_max[0], out=i)
            np.clip(j, 0, self._cell_max[1], out=j)
        j *= self._row_stride
        j += i
        return self._flat.take(j)

    def read_poses(self, poses: np.ndarray) -> np.ndarray:
        """(T, K) `read` at each of (T, 3) poses (x_m, y_m, yaw_rad); pose by pose, so each row is the
        simulator's reading of that pose to the bit."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        out = np.empty((len(poses), len(self._probe)), dtype=self._flat.dtype)
        for t, (x, y, yaw) in enumerate(poses.tolist()):
            out[t] = self.read(x, y, yaw)
        return out
