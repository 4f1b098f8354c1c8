"""`linetracer-run` end to end: what it writes, and one-line errors for bad input."""

import json

import pytest

import live.cli
from live import LiveError, shipped_checkpoint
from live.cli import main
from model.native import load_library
from tests.viz.rrd import assert_verified, assert_views_have_data, read_blueprint, read_recording
from viz import paths

METRIC_KEYS = {"steps", "laps", "laps_driven", "cross_track_mean_m", "cross_track_max_m", "line_losses",
               "line_losses_per_lap", "model", "model_latency_ms", "steps_per_s", "terminated", "sensor_delay",
               "compensate", "baselines", "checkpoint", "track"}


def _run(tmp_path, *flags):
    out = tmp_path / "out"
    rc = main(["--out", str(out), "--no-progress", *flags])
    return rc, out


def test_copy_last_without_checkpoint_writes_a_verified_recording_and_metrics(tmp_path):
    rc, out = _run(tmp_path, "--model", "copy_last", "--steps", "120", "--track", "junction")
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["steps"] == 120 and metrics["track"] == "junction" and not metrics["terminated"]
    assert metrics["model"]["scored_frames"] == 119
    # copy_last is the copy-last-frame baseline: the same error, frame for frame.
    assert metrics["model"]["mse_soft"] == metrics["model"]["copy_last_mse"] > 0
    assert metrics["model_latency_ms"]["count"] == 120 and metrics["model_latency_ms"]["median_ms"] > 0
    assert 0 < metrics["cross_track_mean_m"] < 0.02 and metrics["laps_driven"] > 0
    rrd = out / "live.rrd"
    assert_verified(rrd)
    rec = read_recording(rrd)
    assert rec.rows[paths.CAMERA_FRAME] == 120
    assert rec.rows[paths.CAMERA_PREDICTED] == 119  # every frame after the first, beside its prediction
    assert rec.rows[paths.ERROR_RUNNING] == 119
    assert rec.rows[paths.MAP_CAR] == 120
    # copy_last has no attention and no GU: the layout shows no empty panels for them.
    assert_views_have_data(read_blueprint(rrd), rec)


def test_no_native_runs_the_trace(tmp_path, tiny_checkpoint):
    rc, out = _run(tmp_path, "--checkpoint", str(tiny_checkpoint), "--steps", "5", "--rerun", "none", "--no-native")
    assert rc == 0
    assert json.loads((out / "metrics.json").read_text())["model"]["form"] == "traced"


def test_checkpoint_run_logs_attention_and_representations_and_scores_baselines(tmp_path, tiny_checkpoint):
    rc, out = _run(tmp_path, "--checkpoint", str(tiny_checkpoint), "--steps", "120", "--representation-every", "50",
                   "--baselines", str(tiny_checkpoint), "--record")
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["model"]["name"] == "mtafa" and metrics["model"]["traced"]
    assert metrics["model"]["form"] == ("native" if load_library()[0] is not None else "traced")
    assert metrics["checkpoint"]["checkpoint"] == str(tiny_checkpoint)
    # The same checkpoint as a baseline sees the same frames and commands: the same error.
    assert metrics["baselines"]["mtafa#2"]["mse_soft"] == pytest.approx(metrics["model"]["mse_soft"], rel=1e-6)
    assert (out / "episode.npz").is_file()
    rrd = out / "live.rrd"
    assert_verified(rrd)
    rec = read_recording(rrd)
    assert rec.rows[paths.attention_path(0)] == 120
    assert rec.rows[paths.representation_path(2)] == 3  # steps 0, 50, 100
    assert rec.rows[paths.WHEEL_COMMAND] == 120
    assert_views_have_data(read_blueprint(rrd), rec)


def test_sensor_delay_and_compensation_runs_report_their_errors(tmp_path, tiny_checkpoint):
    rc, out = _run(tmp_path, "--checkpoint", str(tiny_checkpoint), "--steps", "100", "--sensor-delay", "3",
                   "--compensate", "--rerun", "none")
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sensor_delay"] == 3 and metrics["compensate"]
    assert metrics["compensated_vs_current"]["frames"] == 97
    assert metrics["delayed_frame_vs_current"]["frames"] == 97
    assert metrics["rollout_latency_ms"]["count"] == 97
    assert metrics["model"]["scored_frames"] == 96
    assert metrics["rerun"] is None and not (out / "live.rrd").exists()


def test_a_gymnasium_policy_drives_like_the_controller_it_wraps(tmp_path):
    flags = ["--model", "copy_last", "--steps", "80", "--rerun", "none", "--seed", "2", "--explore"]
    rc_a, out_a = _run(tmp_path / "a", *flags)
    rc_b, out_b = _run(tmp_path / "b", *flags, "--policy", "envs.line_tracer:ControllerPolicy")
    assert rc_a == rc_b == 0
    a, b = (json.loads((o / "metrics.json").read_text()) for o in (out_a, out_b))
    assert b["policy"] == "envs.line_tracer:ControllerPolicy"
    assert a["cross_track_mean_m"] == b["cross_track_mean_m"] and a["model"] == b["model"]


def test_gui_overlay_is_not_built_without_gui(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("GuiOverlay built without --gui")

    monkeypatch.setattr(live.cli, "GuiOverlay", refuse)
    rc, _ = _run(tmp_path, "--model", "copy_last", "--steps", "10", "--rerun", "none")
    assert rc == 0


def test_shipped_model_missing_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("live.predictors.SHIPPED_CHECKPOINT", ("model", "no-such-checkpoint.pt"))
    with pytest.raises(LiveError, match="no shipped model"):
        shipped_checkpoint()


@pytest.mark.parametrize("flags, message", [
    (["--checkpoint", "/nonexistent/run"], "checkpoint not found"),
    (["--model", "copy_last", "--track", "moon"], "unknown track 'moon'"),
    (["--model", "copy_last", "--sensor-delay", "-1"], "--sensor-delay must be in"),
    (["--model", "copy_last", "--sensor-delay", "3", "--compensate"], "copy_last's K-step rollout"),
    (["--model", "copy_last", "--compensate"], "--compensate needs --sensor-delay"),
    (["--model", "lstm"], "--model lstm needs --checkpoint"),
    (["--model", "copy_last", "--steps", "0"], "--steps must be >= 1"),
    (["--model", "copy_last", "--policy", "no_such_module:make"], "cannot import"),
    (["--model", "copy_last", "--policy", "envs:NoSuchPolicy"], "has no attribute"),
    (["--model", "copy_last", "--rerun", "carrier-pigeon"], "--rerun must be one of"),
    (["--model", "copy_last", "--rollout-feed", "hard"], "--rollout-feed must be one of"),
], ids=["missing-checkpoint", "unknown-track", "negative-delay", "compensate-copy-last", "compensate-no-delay",
        "weights-needed", "zero-steps", "policy-module", "policy-attribute", "rerun", "rollout-feed"])
def test_bad_input_is_one_line_and_a_nonzero_exit(tmp_path, capsys, flags, message):
    rc, _ = _run(tmp_path, "--steps", "5", *flags) if "--steps" not in flags else _run(tmp_path, *flags)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("linetracer-run: ") and message in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_wrong_model_name_for_a_checkpoint_and_gui_without_display(tmp_path, capsys, monkeypatch, tiny_checkpoint):
    rc, _ = _run(tmp_path, "--checkpoint", str(tiny_checkpoint), "--model", "lstm", "--steps", "5")
    assert rc == 2 and "holds a mtafa model, not --model lstm" in capsys.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    rc, _ = _run(tmp_path, "--model", "copy_last", "--gui", "--steps", "5")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "needs a display" in err and len(err.splitlines()) == 1
