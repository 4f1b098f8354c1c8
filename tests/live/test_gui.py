"""The --gui overlay's geometry and its PyBullet calls, without a display (a fake client records them)."""

import math

import numpy as np
import pytest

from live.gui import MAGENTA, GuiOverlay, floor_points
from robot import CameraSpec, CarSpec

FOOTPRINT = CameraSpec().footprint_car(CameraSpec().mount_m[2] + CarSpec().wheel_radius_m)  # (H, W, 2)


def test_predicted_pixels_land_on_the_floor_under_the_next_pose():
    predicted = np.zeros((8, 12), np.float32)
    predicted[0, 0] = 1.0  # far row, the car's leftmost column
    predicted[7, 11] = 0.5
    predicted[3, 3] = 0.01  # too unlikely to draw
    pose = np.array([1.0, 2.0, math.pi / 2])  # heading +y: the car's left is -x
    points, colors = floor_points(pose, FOOTPRINT, predicted)
    assert points.shape == (2, 3) and colors.shape == (2, 3)
    fx, fy = FOOTPRINT[0, 0]
    assert points[0, :2] == pytest.approx([1.0 - fy, 2.0 + fx])
    assert fy > 0 and points[0, 0] < 1.0  # the left column lies to the car's left
    assert colors[0] == pytest.approx(MAGENTA)
    assert colors[1] == pytest.approx((MAGENTA + 1) / 2)  # half way from the white floor
    assert np.all(points[:, 2] > 0)


class _FakeClient:
    def __init__(self):
        self.points, self.cameras = [], []

    def addUserDebugPoints(self, positions, colors, pointSize, replaceItemUniqueId=-1):  # noqa: N802, N803
        self.points.append((len(positions), replaceItemUniqueId))
        return 7

    def resetDebugVisualizerCamera(self, **kwargs):  # noqa: N802
        self.cameras.append(kwargs)


def test_overlay_replaces_its_points_each_step_and_follows_the_car():
    client = _FakeClient()
    overlay = GuiOverlay(client, FOOTPRINT)
    predicted = np.zeros((8, 12), np.float32)
    predicted[:, 5:7] = 0.9
    overlay.show(np.array([0.0, 0.0, 0.0]), predicted)
    overlay.show(np.array([0.1, 0.0, 0.0]), np.zeros((8, 12), np.float32))  # nothing likely: one hidden point
    assert client.points == [(16, -1), (1, 7)]
    assert client.cameras[-1]["cameraTargetPosition"] == [0.1, 0.0, 0]


class _Shown:
    def __init__(self):
        self.calls = []

    def show(self, pose, predicted):
        self.calls.append((np.array(pose), np.array(predicted)))


def test_the_loop_draws_the_one_step_prediction_or_with_compensation_what_steers():
    from envs import ControllerPolicy, LineTracerEnv
    from live.loop import LoopConfig, drive
    from live.online import OnlineModel
    from model import ModelConfig, build_model

    env = LineTracerEnv(track="base")
    predictor = OnlineModel(build_model("copy_last", ModelConfig()), "copy_last")
    plain, compensated = _Shown(), _Shown()
    drive(env, ControllerPolicy(env), predictor, LoopConfig(steps=30, record=True), overlay=plain)
    result = drive(env, ControllerPolicy(env), predictor,
                   LoopConfig(steps=30, sensor_delay=4, compensate=True, record=True), overlay=compensated)
    env.close()
    assert len(plain.calls) == 30 and len(compensated.calls) == 26
    poses = result.trace["observation.pose"]
    # With compensation: at step k, drawn from pose k (copy_last's rollout is the frame of step k - 4).
    assert np.allclose(compensated.calls[0][0], poses[4])
    assert np.array_equal(compensated.calls[0][1], result.trace["observation.image"][0])
