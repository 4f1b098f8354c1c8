"""The downward 8x12 binary camera and the three binary line sensors.

Both read the floor through `TrackRaster`, the same bitmap the simulator paints into the floor texture.

Camera: a pinhole camera in the car frame at `mount_m`, looking forward-down at `pitch_rad` below the
horizontal (pi/2 = straight down, then the image's "up" is the car's forward direction). Rows run from
the far edge (row 0) to the near edge; columns from the car's left (column 0) to its right, as a
camera sees the floor. Pixel-centre convention: pixel (r, c) is 1 when the floor point hit by the ray
through the image-plane point ((c + 0.5) / W, (r + 0.5) / H) lies on the line. This is OpenGL's
convention, so a `getCameraImage` render with the same view and projection samples the same points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera: 8 rows x 12 columns by default, mounted ahead of the axle looking down.

    With the defaults the footprint on the floor is 12 cm wide x 8 cm long (1 cm per pixel), spanning
    12-20 cm ahead of the axle (clear of the chassis, whose nose is at 11 cm): a 2.5 cm line covers
    2-3 pixels, and at the 0.25 m/s cruising speed the car moves half a pixel per 0.02 s step. The
    mount is 7 cm above the axle, i.e. 10 cm above the floor.
    """

    rows: int = 8
    cols: int = 12
    mount_m: tuple[float, float, float] = (0.16, 0.0, 0.07)  # car frame (x forward, y left, z up)
    pitch_rad: float = math.pi / 2  # below horizontal; pi/2 looks straight down
    # Vertical field of view: 2 * atan(0.04 / 0.10) gives an 8 cm tall footprint from 10 cm height.
    fov_v_rad: float = 2 * math.atan(0.4)

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"CameraSpec.rows/cols must be >= 1, got {self.rows}x{self.cols}")
        if not 0 < self.pitch_rad <= math.pi / 2:
            raise ValueError(f"CameraSpec.pitch_rad must be in (0, pi/2], got {self.pitch_rad}")
        if not 0 < self.fov_v_rad < math.pi:
            raise ValueError(f"CameraSpec.fov_v_rad must be in (0, pi), got {self.fov_v_rad}")
        if self.mount_m[2] <= 0:
            raise ValueError(f"CameraSpec.mount_m z must be above the floor, got {self.mount_m}")
        # Every pixel ray must hit the floor: the top edge of the view must point below the horizon.
        if self.pitch_rad - self.fov_v_rad / 2 <= 0.01:
            raise ValueError(
                f"CameraSpec.pitch_rad {self.pitch_rad} with fov_v_rad {self.fov_v_rad} looks above the horizon"
            )

    @property
    def aspect(self) -> float:
        return self.cols / self.rows

    def axes_car(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, up) unit vectors of the camera in the car frame."""
        p = self.pitch_rad
        forward = np.array([math.cos(p), 0.0, -math.sin(p)])
        right = np.array([0.0, -1.0, 0.0])
        up = np.cross(right, forward)
        return forward, right, up

    def ray_dirs_car(self) -> np.ndarray:
        """Ray directions through every pixel centre, car frame, (3, rows*cols) in row-major order."""
        forward, right, up = self.axes_car()
        tan_v = math.tan(self.fov_v_rad / 2)
        tan_h = tan_v * self.aspect
        c = (np.arange(self.cols) + 0.5) / self.cols * 2 - 1  # (W,) -1 at left edge
        r = 1 - (np.arange(self.rows) + 0.5) / self.rows * 2  # (H,) +1 at top edge
        uu, vv = np.meshgrid(c * tan_h, r * tan_v)  # (H, W)
        dirs = forward[:, None] + right[:, None] * uu.ravel() + up[:, None] * vv.ravel()  # (3, H*W)
        return dirs

    def footprint_car(self, mount_height_above_floor_m: float) -> np.ndarray:
        """Floor points seen by each pixel centre with the car level, car frame xy, (H, W, 2)."""
        dirs = self.ray_dirs_car()  # (3, H*W)
        s = mount_height_above_floor_m / -dirs[2]
        xy = np.array(self.mount_m[:2])[:, None] + s * dirs[:2]  # (2, H*W)
        return xy.T.reshape(self.rows, self.cols, 2)


@dataclass(frozen=True)
class LineSensorSpec:
    """Three downward point sensors (left, centre, right) under the front of the car.

    Spaced 1.5 cm apart across a 2.5 cm line: centred on the line, only the centre one fires; 1 cm
    off, the centre and one side fire; 2 cm off, one side only.
    """

    x_m: float = 0.07
    spacing_m: float = 0.015

    def __post_init__(self) -> None:
        if not self.spacing_m > 0:
            raise ValueError(f"LineSensorSpec.spacing_m must be positive, got {self.spacing_m}")

    def points_car(self) -> np.ndarray:
        """(3, 2) car-frame xy of the left, centre and right sensors."""
        return np.array([[self.x_m, self.spacing_m], [self.x_m, 0.0], [self.x_m, -self.spacing_m]])
