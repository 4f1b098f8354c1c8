"""`--gui`: the predicted next frame drawn into PyBullet's window, each likely-line pixel a magenta point on the
floor where it will be seen from the next pose (the Rerun map shows the same), and a camera that follows
the car. Only built when the simulator has a GUI client; everything here is PyBullet debug drawing.
"""

from __future__ import annotations

import math

import numpy as np

# Pixels below this probability are not drawn (as viz.map_view leaves them out of the map).
MIN_PROBABILITY = 0.05
POINT_SIZE_PX = 6
FLOOR_Z_M = 0.002  # just above the painted floor texture (at 0.5 mm)
MAGENTA = np.array([0.85, 0.1, 0.85])
WHITE = np.array([1.0, 1.0, 1.0])
# A point far below the floor: PyBullet cannot replace a points item with zero points.
HIDDEN = [[0.0, 0.0, -10.0]]


def floor_points(next_pose: np.ndarray, footprint_car: np.ndarray, predicted: np.ndarray,
                 min_probability: float = MIN_PROBABILITY) -> tuple[np.ndarray, np.ndarray]:
    """World points (K, 3) and RGB colours (K, 3) in [0, 1] of the predicted pixels at least `min_probability`
    likely: `next_pose` (3,) x_m, y_m, yaw_rad; `footprint_car` (H, W, 2); `predicted` (H, W) probabilities.
    The colour runs from white (the floor) to magenta with the probability."""
    p = np.clip(np.asarray(predicted, dtype=np.float64).reshape(-1), 0.0, 1.0)  # (H*W,)
    keep = p >= min_probability
    xy = np.asarray(footprint_car, dtype=np.float64).reshape(-1, 2)[keep]  # (K, 2) car frame
    x, y, yaw = (float(v) for v in next_pose)
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.empty((len(xy), 3))
    world[:, 0] = x + c * xy[:, 0] - s * xy[:, 1]
    world[:, 1] = y + s * xy[:, 0] + c * xy[:, 1]
    world[:, 2] = FLOOR_Z_M
    colors = WHITE + p[keep, None] * (MAGENTA - WHITE)  # (K, 3)
    return world, colors


class GuiOverlay:
    """Redraws the predicted pixels each step in the window of `client` (a GUI `BulletClient`)."""

    def __init__(self, client, footprint_car: np.ndarray, follow: bool = True) -> None:
        self.client = client
        self.footprint_car = np.asarray(footprint_car, dtype=np.float64)
        self.follow = follow
        self._item = -1

    def show(self, next_pose: np.ndarray, predicted: np.ndarray, pose: np.ndarray | None = None) -> None:
        """Draw `predicted` (H, W) from `next_pose`; move the camera to `pose` (default `next_pose`)."""
        points, colors = floor_points(next_pose, self.footprint_car, predicted)
        positions = points.tolist() if len(points) else HIDDEN
        rgb = colors.tolist() if len(points) else [[1.0, 1.0, 1.0]]
        if self._item < 0:
            self._item = self.client.addUserDebugPoints(positions, rgb, pointSize=POINT_SIZE_PX)
        else:
            self._item = self.client.addUserDebugPoints(positions, rgb, pointSize=POINT_SIZE_PX,
                                                        replaceItemUniqueId=self._item)
        if self.follow:
            x, y, yaw = (float(v) for v in (next_pose if pose is None else pose))
            self.client.resetDebugVisualizerCamera(cameraDistance=0.6, cameraYaw=math.degrees(yaw) - 90,
                                                   cameraPitch=-60, cameraTargetPosition=[x, y, 0])
