import math

import numpy as np
import pytest

from robot import CameraSpec, LineFollower, Simulator, make_track


@pytest.fixture(scope="module")
def sim():
    s = Simulator(make_track("base"))
    yield s
    s.close()


def _place_on_straight(sim, lateral_m: float):
    # The bottom straight runs along +x at y = 0.5; a car left of it sits at larger y.
    sim.reset((-1.0, 0.5 + lateral_m, 0.0))
    return sim.observe()


def test_camera_sees_the_line_centred_when_the_car_is_centred(sim):
    image = _place_on_straight(sim, 0.0).image
    assert image.shape == (8, 12) and image.dtype == np.uint8
    # A 2.5 cm line under 1 cm pixels, centred: the two middle columns in every row, symmetric.
    assert (image[:, 5] == 1).all() and (image[:, 6] == 1).all()
    assert image.sum() == 16
    np.testing.assert_array_equal(image, image[:, ::-1])


@pytest.mark.parametrize("lateral_m", [0.02, -0.02, 0.04])
def test_camera_shows_the_line_shifted_the_right_way(sim, lateral_m):
    image = _place_on_straight(sim, lateral_m).image
    cols = np.arange(12)
    centroid = (image * cols).sum() / image.sum()
    # Car left of the line (positive offset) -> line on the right of the image (higher columns),
    # by one column per centimetre.
    assert centroid - 5.5 == pytest.approx(lateral_m * 100, abs=0.35)


@pytest.mark.parametrize("lateral_m,expected", [(0.0, [0, 1, 0]), (0.01, [0, 1, 1]), (-0.01, [1, 1, 0]),
                                                 (0.02, [0, 0, 1]), (0.05, [0, 0, 0])])
def test_line_sensors_fire_correctly(sim, lateral_m, expected):
    assert _place_on_straight(sim, lateral_m).line_sensors.tolist() == expected


def test_camera_agrees_with_pybullet_rendering_over_a_drive():
    """Threshold PyBullet's own render of the camera view (10x resolution, block mean > 0.5) and
    compare with the computed frame along part of a lap, curves included."""
    sim = Simulator(make_track("base"))
    ctl = LineFollower(seed=3)
    agreement = []
    try:
        for k in range(600):
            obs = sim.observe()
            if k % 20 == 0:
                dark = sim.render_camera(10).mean(axis=2) < 128  # (80, 120)
                rendered = dark.reshape(8, 10, 12, 10).mean(axis=(1, 3)) > 0.5
                agreement.append((rendered == obs.image.astype(bool)).mean())
            sim.step(ctl.act(obs.image, obs.line_sensors))
    finally:
        sim.close()
    assert np.mean(agreement) >= 0.98
    assert min(agreement) >= 0.9


def test_camera_footprint_geometry():
    cam = CameraSpec()
    foot = cam.footprint_car(0.10)  # (8, 12, 2)
    # 1 cm pixels, 12 cm x 8 cm, centred 16 cm ahead of the axle; row 0 farthest, column 0 leftmost.
    assert foot[0, 0, 0] > foot[-1, 0, 0] and foot[0, 0, 1] > foot[0, -1, 1]
    assert foot[0, 0, 0] - foot[-1, 0, 0] == pytest.approx(0.07)
    assert foot[0, 0, 1] - foot[0, -1, 1] == pytest.approx(0.11)
    assert foot[..., 0].mean() == pytest.approx(0.16)


def test_camera_spec_rejects_a_view_above_the_horizon():
    with pytest.raises(ValueError, match="horizon"):
        CameraSpec(pitch_rad=0.3, fov_v_rad=math.radians(60))
