import numpy as np
import pytest

from tests.viz.rrd import assert_verified, assert_views_have_data, read_blueprint, read_recording
from viz import paths, sink
from viz.training_view import TrainingView, training_blueprint

L, N, T = 3, 3, 6
# (C_l, h_l, w_l) of the default MT-AFA-PredNet (model.ModelConfig: unit_channels (4, 8, 8), 8 x 12 frames
# pooled by 2 per layer) and its generated images (target_channels (1, 4, 8)).
UNIT_SHAPES = [(4, 8, 12), (8, 4, 6), (8, 2, 3)]
IMAGE_SHAPES = [(1, 8, 12), (4, 4, 6), (8, 2, 3)]


def _sequence(seed: int, t: int = T) -> dict:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 2, (t, 8, 12), dtype=np.uint8)
    return dict(
        frames=frames,
        predictions=frames[:, None].astype(np.float32),  # (T, 1, H, W): a perfect predictor
        actions=rng.normal(size=(t, 2)),
        attention=[rng.dirichlet(np.ones(N), t) for _ in range(L)],
        unit_outputs=[np.tanh(rng.normal(size=(t, N, *s))).astype(np.float32) for s in UNIT_SHAPES],
        unit_images=[rng.random((t, N, *s)).astype(np.float32) for s in IMAGE_SHAPES],
        representation_change=[np.r_[np.nan, rng.random(t - 1)] for _ in range(L)],
    )


@pytest.fixture(scope="module")
def training_file(tmp_path_factory):
    if sink.rerun_cli() is None:
        pytest.skip("the rerun CLI (bundled with rerun-sdk) is not installed, so .rrd files cannot be verified")
    path = tmp_path_factory.mktemp("train") / "train.rrd"
    sequences = [_sequence(1), _sequence(2)]
    with sink.open_recording("linetracer-train", "file", path, training_blueprint(L, N)) as opened:
        logger = TrainingView(opened.stream, L, N, flush_every=4)
        for step in range(10):  # 10 is not a multiple of flush_every: close must send the rest
            logger.log_train_loss(step, 1.0 / (step + 1), [0.3, 0.2, 0.1])
        logger.log_validation_loss(9, 0.7, [0.5, 0.4, 0.3])
        logger.log_activity(9, [1.0, 0.4, 0.2], [None, 0.0, 0.125])
        logger.log_validation_sequence(5, **sequences[0])
        logger.log_validation_sequence(10, **sequences[1])
        logger.close()
    return path, sequences


def test_training_file_is_verified_with_every_loss(training_file):
    path, _ = training_file
    assert_verified(path)
    rec = read_recording(path)
    assert rec.rows[paths.LOSS_TRAIN] == 10 and rec.rows[paths.LOSS_VALIDATION] == 1
    assert rec.column(paths.LOSS_TRAIN, paths.TIMELINE_TRAIN_STEP) == list(range(10))
    for layer in range(L):
        assert rec.rows[paths.layer_error_path("train", layer)] == 10
        assert rec.rows[paths.layer_error_path("validation", layer)] == 1
        assert rec.rows[paths.activity_path("temporal_std_ratio", layer)] == 1
    # The frame layer has no learned target: no constant-target series for it.
    assert paths.activity_path("constant_targets", 0) not in rec.rows
    assert all(rec.rows[paths.activity_path("constant_targets", layer)] == 1 for layer in range(1, L))


def test_sequences_lie_end_to_end_on_val_frame(training_file):
    path, _ = training_file
    rec = read_recording(path)
    frames = rec.rows_by(paths.VALIDATION_FRAME, paths.TIMELINE_VAL_FRAME, paths.TIMELINE_TRAIN_STEP)
    # Sequence 1 on frames 0..5, one empty frame, sequence 2 on 7..12; each frame knows its train_step.
    assert frames == {**{k: 5 for k in range(T)}, **{k: 10 for k in range(T + 1, 2 * T + 1)}}
    for entity in (paths.VALIDATION_PREDICTED, paths.VALIDATION_DIFF, paths.generated_image_path(0, 2)):
        assert rec.rows[entity] == 2 * T, entity
    # A sequence's per-frame series are one bar chart per sequence, at its first val_frame and at its
    # train_step: the layout opens on train_step, where a val_frame-only series would show nothing.
    for series in (paths.validation_series_path(paths.VALIDATION_COMMAND, "left"),
                   paths.validation_series_path(paths.validation_attention_path(0), "unit2"),
                   paths.validation_change_path(1)):
        assert rec.rows_by(series, paths.TIMELINE_VAL_FRAME, paths.TIMELINE_TRAIN_STEP) == {0: 5, T + 1: 10}, series
    assert not any(e.startswith(paths.ATTENTION) for e in rec.rows)  # the live loop's time series, not training's


def test_units_are_tensors_with_named_dims(training_file):
    path, sequences = training_file
    rec = read_recording(path)
    for layer, (c, h, w) in enumerate(UNIT_SHAPES):
        assert rec.rows[paths.representation_path(layer)] == 2 * T
        data = rec.column(paths.representation_path(layer), "Tensor:data")[0][0]
        assert data["shape"] == [N, c, h, w] and data["names"] == ["unit", "channel", "height", "width"]
        np.testing.assert_allclose(np.array(data["buffer"], dtype=np.float32).reshape(N, c, h, w),
                                   sequences[0]["unit_outputs"][layer][0], rtol=1e-6)
    for layer in (1, 2):
        assert rec.rows[paths.generated_tensor_path(layer)] == 2 * T


def test_frame_error_scores_model_and_copy_last(training_file):
    path, sequences = training_file
    rec = read_recording(path)
    f = sequences[0]["frames"].astype(float)
    for name, expected in (("model", np.zeros(T - 1)),  # the predictions were the frames themselves
                           ("copy_last", np.abs(f[1:] - f[:-1]).mean(axis=(1, 2)))):
        series = paths.validation_series_path(paths.VALIDATION_FRAME_ERROR, name)
        first = rec.rows_by(series, paths.TIMELINE_TRAIN_STEP, "BarChart:values")[5][0]  # the sequence at step 5
        np.testing.assert_allclose(np.array(first["buffer"], dtype=np.float64).reshape(-1), expected)
        # Bars at frames 1..T-1 (frame 0 is never scored), the model's left of copy-last's.
        abscissa = np.array(rec.rows_by(series, paths.TIMELINE_TRAIN_STEP, "BarChart:abscissa")[5][0]["buffer"])
        np.testing.assert_allclose(abscissa, np.arange(1, T) + (-0.2 if name == "model" else 0.2))


def test_training_blueprint_lays_out_every_unit(training_file):
    path, _ = training_file
    blueprint = read_blueprint(path)
    assert blueprint.time_panel_timeline == paths.TIMELINE_TRAIN_STEP
    tensor_origins = [v["origin"] for v in blueprint.views if v["class"] == "Tensor"]
    for layer in range(L):
        assert tensor_origins.count(paths.representation_path(layer)) == N
    # Each unit's view pins its own unit index (dimension 0).
    units = sorted(s["indices"][0]["index"] for s in blueprint.tensor_slices)
    assert units == sorted(list(range(N)) * (2 * L - 1))
    assert_views_have_data(blueprint, read_recording(path))


def test_shapes_are_checked_before_anything_is_sent():
    logger = TrainingView(None, L, N)
    logger.log_validation_sequence(0, **_sequence(0))  # None stream: returns at once
    logger.stream = object()  # would fail on first use
    bad = _sequence(0)
    bad["attention"] = bad["attention"][:2]
    with pytest.raises(ValueError, match="one entry per layer"):
        logger.log_validation_sequence(0, **bad)
    bad = _sequence(0)
    bad["unit_outputs"][1] = bad["unit_outputs"][1][:, :2]
    with pytest.raises(ValueError, match=r"unit_outputs\[1\]"):
        logger.log_validation_sequence(0, **bad)
    with pytest.raises(ValueError, match="num_layers"):
        TrainingView(None, 0, N)
