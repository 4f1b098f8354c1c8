import math

import numpy as np
import pytest

from tests.viz.rrd import footprint_car, read_recording
from viz import images, map_view, paths, sink


def test_diff_overlay_colours_hits_misses_false_alarms_and_negatives():
    actual = np.array([[1, 1, 0, 0]], dtype=np.uint8)
    predicted = np.array([[0.9, 0.2, 0.7, 0.1]], dtype=np.float32)
    out = images.diff_overlay(actual, predicted)
    assert out.shape == (1, 4, 3) and out.dtype == np.uint8
    expected = [images.COLOR_HIT, images.COLOR_MISS, images.COLOR_FALSE_ALARM, images.COLOR_CORRECT_NEGATIVE]
    np.testing.assert_array_equal(out[0], np.array(expected, dtype=np.uint8))


def test_diff_overlay_threshold_and_time_axis():
    actual = np.zeros((3, 2, 2), dtype=np.uint8)
    predicted = np.full((3, 2, 2), 0.5, dtype=np.float32)
    # At the threshold a pixel counts as predicted line: false alarms everywhere.
    assert (images.diff_overlay(actual, predicted) == images.COLOR_FALSE_ALARM).all()
    assert (images.diff_overlay(actual, predicted, threshold=0.6) == images.COLOR_CORRECT_NEGATIVE).all()
    with pytest.raises(ValueError, match="differ in shape"):
        images.diff_overlay(actual, predicted[:2])


def test_grey_levels_stay_off_both_themes_backgrounds():
    floor, line = images.FLOOR_GREY, images.LINE_GREY
    np.testing.assert_array_equal(images.to_gray_u8(np.array([0, 1], dtype=np.uint8)), [floor, line])
    np.testing.assert_array_equal(images.to_gray_u8(np.array([-0.5, 0.0, 0.5, 1.0, 1.2])),
                                  [floor, floor, round((floor + line) / 2), line, line])
    # The viewer's panels: near-black (dark theme) and white (light theme); a frame is neither.
    assert 25 <= floor and line <= 230 and line - floor >= 150
    grey = np.array([3, 200], dtype=np.uint8)
    np.testing.assert_array_equal(images.to_gray_u8(grey), grey)


def test_squeeze_channel():
    assert images.squeeze_channel(np.zeros((5, 1, 8, 12)), "frames", 3).shape == (5, 8, 12)
    with pytest.raises(ValueError, match="frames must have 3 axes"):
        images.squeeze_channel(np.zeros((5, 2, 8, 12)), "frames", 3)


def test_car_to_world_rotates_then_translates():
    pose = np.array([[1.0, 2.0, math.pi / 2], [0.0, 0.0, 0.0]])
    points = np.array([[0.1, 0.0], [0.0, 0.2]])  # ahead, left
    world = map_view.car_to_world(pose, points)
    assert world.shape == (2, 2, 2)
    # Facing +y: ahead is +y, left is -x.
    np.testing.assert_allclose(world[0], [[1.0, 2.1], [0.8, 2.0]], atol=1e-12)
    np.testing.assert_allclose(world[1], points)
    assert map_view.car_to_world(pose, footprint_car()).shape == (2, 8, 12, 2)


def test_the_footprint_fixture_is_the_default_cameras():
    from robot import CameraSpec, CarSpec  # viz itself never imports robot; its tests may check against it

    camera, car = CameraSpec(), CarSpec()
    np.testing.assert_allclose(footprint_car(), camera.footprint_car(camera.mount_m[2] + car.wheel_radius_m),
                               atol=1e-9)


def test_footprint_outline_encloses_the_pixels_with_half_a_pixel_to_spare():
    foot = footprint_car()
    outline = map_view.footprint_outline_car(foot)
    assert outline.shape == (5, 2)
    np.testing.assert_allclose(outline[0], outline[-1])
    np.testing.assert_allclose(outline[:, 0].min(), 0.12, atol=1e-12)  # 12-20 cm ahead
    np.testing.assert_allclose(outline[:, 0].max(), 0.20, atol=1e-12)
    np.testing.assert_allclose(np.ptp(outline[:, 1]), 0.12, atol=1e-12)  # 12 cm wide


def test_to_view_flips_y_only():
    np.testing.assert_array_equal(map_view.to_view(np.array([[1.0, 2.0]])), [[1.0, -2.0]])


def test_predicted_pixels_fade_with_probability_and_unlikely_ones_are_left_out(rrd_dir):
    foot = footprint_car(1, 4)
    predicted = np.array([[[0.0, 0.04, 0.5, 1.0]]], dtype=np.float32)  # (T=1, H=1, W=4)
    with sink.open_recording("linetracer-test", "file", rrd_dir / "p.rrd") as opened:
        map_view.send_predicted_pixels(opened.stream, paths.control_indexes([7], [0.14]), np.zeros((1, 3)), foot,
                                       predicted)
    rec = read_recording(rrd_dir / "p.rrd")
    colors = rec.rows_by(paths.MAP_FOOTPRINT_PREDICTED, paths.TIMELINE_STEP, "Points2D:colors")[7]
    np.testing.assert_array_equal(np.array(colors, dtype=np.uint64) & 0xFF, [128, 255])
    positions = rec.rows_by(paths.MAP_FOOTPRINT_PREDICTED, paths.TIMELINE_STEP, "Points2D:positions")[7]
    np.testing.assert_allclose(positions, map_view.to_view(foot[0, 2:]), atol=1e-6)
