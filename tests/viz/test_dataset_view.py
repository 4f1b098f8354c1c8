import math

import numpy as np
import pytest

from tests.viz.rrd import (assert_verified, assert_views_have_data, circle_track, footprint_car, read_blueprint,
                           read_recording)
from viz import map_view, paths, sink
from viz.dataset_view import dataset_blueprint, log_episode

T = 240  # past 4.1 s, where float seconds truncate to the wrong nanosecond


def _episode(t: int = T) -> dict:
    rng = np.random.default_rng(0)
    k = np.arange(t)
    yaw = 0.01 * k
    frames = rng.integers(0, 2, (t, 8, 12), dtype=np.uint8)
    frames[3] = 0  # the line lost: no pixel to draw on the floor
    return dict(
        frames=frames,
        line_sensors=rng.integers(0, 2, (t, 3), dtype=np.uint8),
        wheel_velocity=rng.normal(size=(t, 2)).astype(np.float32),
        actions=rng.normal(size=(t, 2)).astype(np.float32),
        pose=np.stack([np.cos(yaw), np.sin(yaw), yaw + math.pi / 2], axis=1),
        timestamps=k * 0.02,
        track_lines=circle_track(),
        footprint_car=footprint_car(),
        labels={"label.line": rng.integers(0, 2, t).astype(np.int16), "label.line_lost": rng.random(t) < 0.1},
        sensors_car=np.array([[0.07, 0.015], [0.07, 0.0], [0.07, -0.015]]),
    )


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory):
    if sink.rerun_cli() is None:
        pytest.skip("the rerun CLI (bundled with rerun-sdk) is not installed, so .rrd files cannot be verified")
    path = tmp_path_factory.mktemp("dataset") / "episode.rrd"
    episode = _episode()
    with sink.open_recording("linetracer-dataset", "file", path, dataset_blueprint()) as opened:
        log_episode(opened.stream, **episode)
    return path, episode


def test_episode_file_is_verified_and_holds_every_step(episode_file):
    path, _ = episode_file
    assert_verified(path)
    rec = read_recording(path)
    for entity in (paths.CAMERA_FRAME, paths.LINE_SENSORS, paths.WHEEL_VELOCITY, paths.WHEEL_COMMAND,
                   paths.MAP_PATH, paths.MAP_CAR, paths.MAP_FOOTPRINT, paths.MAP_FOOTPRINT_PIXELS, paths.MAP_SENSORS,
                   paths.label_path("label.line"), paths.label_path("label.line_lost")):
        assert rec.rows[entity] == T, entity
    assert {paths.MAP_TRACK, paths.MAP_DRIVEN, paths.CAMERA_FRAME} <= rec.static


def test_episode_times_and_pixels_land_where_they_should(episode_file):
    path, episode = episode_file
    rec = read_recording(path)
    times = rec.rows_by(paths.CAMERA_FRAME, paths.TIMELINE_STEP, paths.TIMELINE_SIM_TIME)
    assert times[205] == 4_100_000_000  # nanoseconds, rounded, not truncated
    # Each step draws its line pixels where they lie on the floor at that pose, y flipped for the view.
    positions = rec.rows_by(paths.MAP_FOOTPRINT_PIXELS, paths.TIMELINE_STEP, "Points2D:positions")
    k = 17
    lit = episode["frames"][k].reshape(-1) == 1
    expected = map_view.to_view(map_view.car_to_world(episode["pose"][k], footprint_car().reshape(-1, 2))[0])
    np.testing.assert_allclose(np.array(positions[k]), expected[lit], atol=1e-6)
    assert positions[3] == []  # nothing seen, nothing drawn (not the previous step's pixels)


def test_episode_blueprint_points_at_logged_entities(episode_file):
    path, _ = episode_file
    blueprint = read_blueprint(path)
    assert {v["origin"] for v in blueprint.views} >= {paths.CAMERA_FRAME, paths.MAP, paths.WHEELS}
    assert blueprint.time_panel_timeline == paths.TIMELINE_STEP
    assert paths.MAP_PATH in blueprint.override_paths  # the path grows up to the cursor
    assert_views_have_data(blueprint, read_recording(path))


def test_episode_shapes_are_checked():
    episode = _episode(10)
    episode["pose"] = episode["pose"][:9]
    with pytest.raises(ValueError, match="pose must have shape"):
        log_episode(object(), **episode)
    log_episode(None, **_episode(10))  # the none sink: nothing to do, no error
