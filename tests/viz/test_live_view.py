import math

import numpy as np
import pytest

from tests.viz.rrd import (assert_verified, assert_views_have_data, circle_track, footprint_car, read_blueprint,
                           read_recording)
from viz import map_view, paths, sink
from viz.live_view import LiveLogConfig, LiveLogger, live_blueprint

L, N, STEPS = 2, 3, 250
UNIT_SHAPES = [(4, 8, 12), (8, 4, 6)]  # (C_l, h_l, w_l): the first two layers of the default MT-AFA-PredNet


def _pose(k: int) -> np.ndarray:
    a = 0.004 * k
    return np.array([math.cos(a), math.sin(a), a + math.pi / 2])


@pytest.fixture(scope="module")
def live_file(tmp_path_factory):
    if sink.rerun_cli() is None:
        pytest.skip("the rerun CLI (bundled with rerun-sdk) is not installed, so .rrd files cannot be verified")
    path = tmp_path_factory.mktemp("live") / "live.rrd"
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 2, (STEPS + 1, 8, 12), dtype=np.uint8)
    config = LiveLogConfig(flush_every=100, representation_every=100, error_window=3)
    with sink.open_recording("linetracer-live", "file", path, live_blueprint(L, N)) as opened:
        logger = LiveLogger(opened.stream, num_layers=L, num_units=N, footprint_car=footprint_car(),
                            track_lines=circle_track(), config=config)
        for k in range(STEPS):
            # An oracle predictor: the prediction of i_{k+1} is i_{k+1}, so the model's error is zero.
            logger.log_step(k, 0.02 * k, frames[k], _pose(k), rng.normal(size=2),
                            predicted_next=frames[k + 1].astype(np.float32),
                            attention=[rng.dirichlet(np.ones(N)) for _ in range(L)], command=rng.normal(size=2),
                            next_pose=_pose(k + 1),
                            representations=[rng.normal(size=(N, *s)) for s in UNIT_SHAPES]
                            if logger.wants_representations(k) else None)
        logger.close()
    return path, frames, logger


def test_live_file_is_verified_and_every_step_arrives(live_file):
    path, _, _ = live_file
    assert_verified(path)
    rec = read_recording(path)
    for entity in (paths.CAMERA_FRAME, paths.CAMERA_PREDICTED_NEXT, paths.MAP_PATH, paths.MAP_CAR,
                   paths.MAP_FOOTPRINT_PIXELS, paths.MAP_FOOTPRINT_PREDICTED, paths.WHEEL_VELOCITY,
                   paths.WHEEL_COMMAND, paths.attention_path(0), paths.attention_path(1)):
        assert rec.rows[entity] == STEPS, entity  # 250: the last 50 arrive with close()
    # Step 0 has no earlier prediction to score.
    for entity in (paths.CAMERA_PREDICTED, paths.CAMERA_DIFF, paths.ERROR_RUNNING):
        assert rec.rows[entity] == STEPS - 1, entity
    assert rec.column(paths.representation_path(1), paths.TIMELINE_STEP) == [0, 100, 200]
    assert paths.MAP_TRACK in rec.static


def test_running_errors_of_model_and_copy_last(live_file):
    path, frames, logger = live_file
    errors = read_recording(path).rows_by(paths.ERROR_RUNNING, paths.TIMELINE_STEP, "Scalars:scalars")
    f = frames.astype(float)
    copy_last = np.abs(f[1:STEPS] - f[: STEPS - 1]).mean(axis=(1, 2))  # step k scores i_{k-1} as the guess
    for k in (1, 2, 3, 150, STEPS - 1):  # windows that cross the flush at step 100 and the start
        model, running_copy = errors[k]
        assert model == 0.0
        assert running_copy == pytest.approx(copy_last[max(0, k - 3): k].mean())
    assert logger.running_errors == pytest.approx((0.0, copy_last[-3:].mean()))


def test_predicted_pixels_land_on_the_next_pose_footprint(live_file):
    path, frames, _ = live_file
    rec = read_recording(path)
    k = 123
    positions = rec.rows_by(paths.MAP_FOOTPRINT_PREDICTED, paths.TIMELINE_STEP, "Points2D:positions")[k]
    expected = map_view.to_view(map_view.car_to_world(_pose(k + 1), footprint_car().reshape(-1, 2))[0])
    line = frames[k + 1].reshape(-1) == 1  # the oracle's probabilities are 0 or 1: only the 1s are drawn
    np.testing.assert_allclose(np.array(positions), expected[line], atol=1e-6)
    colors = rec.rows_by(paths.MAP_FOOTPRINT_PREDICTED, paths.TIMELINE_STEP, "Points2D:colors")[k]
    alpha = np.array(colors, dtype=np.uint64) & 0xFF  # RGBA packed as 0xRRGGBBAA
    assert (alpha == 255).all()


def test_live_blueprint(live_file):
    path, _, _ = live_file
    blueprint = read_blueprint(path)
    assert blueprint.time_panel_timeline == paths.TIMELINE_STEP
    assert paths.MAP_PATH in blueprint.override_paths
    origins = [v["origin"] for v in blueprint.views]
    assert {paths.CAMERA_FRAME, paths.CAMERA_PREDICTED, paths.CAMERA_DIFF, paths.CAMERA_PREDICTED_NEXT,
            paths.MAP, paths.ERROR_RUNNING, paths.WHEELS} <= set(origins)
    assert origins.count(paths.representation_path(0)) == N
    assert_views_have_data(blueprint, read_recording(path))


def test_none_stream_and_config_checks():
    logger = LiveLogger(None, num_layers=1, num_units=1, footprint_car=footprint_car())
    assert not logger.wants_representations(0)
    logger.log_step(0, 0.0, np.zeros((8, 12)), np.zeros(3), np.zeros(2))
    logger.close()
    with pytest.raises(ValueError, match="flush_every"):
        LiveLogConfig(flush_every=0)
    with pytest.raises(ValueError, match="threshold"):
        LiveLogConfig(threshold=1.0)
    with pytest.raises(ValueError, match="footprint_car"):
        LiveLogger(None, num_layers=1, num_units=1, footprint_car=np.zeros((8, 12)))


def test_buffered_rows_survive_a_caller_that_reuses_its_arrays(rrd_dir):
    frame, pose, wheels = np.zeros((8, 12), dtype=np.uint8), np.zeros(3), np.zeros(2)
    with sink.open_recording("linetracer-live", "file", rrd_dir / "reuse.rrd") as opened:
        logger = LiveLogger(opened.stream, num_layers=1, num_units=1, footprint_car=footprint_car(),
                            config=LiveLogConfig(flush_every=10))
        for k in range(5):  # one flush at close: all five rows wait in the buffer
            frame[:] = 0
            frame[0, k] = 1
            pose[0] = 0.1 * k
            wheels[:] = k
            logger.log_step(k, 0.02 * k, frame, pose, wheels)
        logger.close()
    rec = read_recording(rrd_dir / "reuse.rrd")
    velocity = rec.rows_by(paths.WHEEL_VELOCITY, paths.TIMELINE_STEP, "Scalars:scalars")
    assert velocity == {k: [float(k), float(k)] for k in range(5)}
    path = rec.rows_by(paths.MAP_PATH, paths.TIMELINE_STEP, "Points2D:positions")
    np.testing.assert_allclose([path[k][0][0] for k in range(5)], 0.1 * np.arange(5), atol=1e-6)
    buffers = rec.rows_by(paths.CAMERA_FRAME, paths.TIMELINE_STEP, "Image:buffer")
    assert [int(np.argmax(buffers[k])) for k in range(5)] == list(range(5))  # pixel (0, k) lit at step k
