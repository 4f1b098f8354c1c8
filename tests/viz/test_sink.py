import json
import socket
import subprocess

import numpy as np
import pytest
import rerun as rr

from tests.viz.rrd import assert_verified, read_recording
from viz import paths, sink
from viz.training_view import TrainingView, training_blueprint


@pytest.mark.parametrize(("text", "kind", "target"), [
    ("file", "file", None),
    ("file out/x.rrd", "file", "out/x.rrd"),
    ("spawn", "spawn", None),
    ("none", "none", None),
    ("connect", "connect", None),
    ("connect 10.0.0.7:9877", "connect", "rerun+http://10.0.0.7:9877/proxy"),
    ("connect rerun+http://127.0.0.1:9876/proxy", "connect", "rerun+http://127.0.0.1:9876/proxy"),
    ("  connect   localhost:9000 ", "connect", "rerun+http://localhost:9000/proxy"),
])
def test_parse_sink_accepts_the_cli_spellings(text, kind, target):
    assert sink.parse_sink(text) == sink.SinkSpec(kind, target)


@pytest.mark.parametrize("text", ["", "viewer", "spawn now", "none please", "connect a:1 b:2",
                                  "connect http://127.0.0.1:9876", "connect 127.0.0.1", "file a b"])
def test_parse_sink_rejects_bad_specs_in_one_line(text):
    with pytest.raises(ValueError) as err:
        sink.parse_sink(text)
    assert "\n" not in str(err.value) and "--rerun" in str(err.value)


def test_file_sink_writes_a_verified_file_with_the_version_beside_it(rrd_dir):
    path = rrd_dir / "run" / "train.rrd"  # the folder does not exist yet
    with sink.open_recording("linetracer-test", "file", path, training_blueprint(1, 2), name="unit test") as opened:
        assert opened.path == path
        TrainingView(opened.stream, 1, 2).log_validation_loss(3, 0.5, [0.4])
    assert_verified(path)
    info = json.loads((rrd_dir / "run" / "train.rrd.json").read_text())
    assert info["rerun_sdk_version"] == rr.__version__ == sink.RERUN_SDK_VERSION
    assert info["rerun_sdk_version"].startswith("0.41.")  # the version pyproject.toml pins
    assert info["file"] == "train.rrd" and info["application_id"] == "linetracer-test"
    assert read_recording(path).rows[paths.LOSS_VALIDATION] == 1
    # The layout is made active, so a viewer that kept an older one for this application shows this one.
    printed = subprocess.run([*sink.rerun_cli(), "rrd", "print", str(path)], capture_output=True, text=True,
                             check=True).stdout
    assert "BlueprintActivationCommand" in printed and "make_active: true" in printed


def test_file_spec_with_a_path_overrides_the_default(rrd_dir):
    with sink.open_recording("linetracer-test", f"file {rrd_dir / 'other.rrd'}", rrd_dir / "default.rrd") as opened:
        assert opened.path == rrd_dir / "other.rrd"
    assert (rrd_dir / "other.rrd").exists() and not (rrd_dir / "default.rrd").exists()


def test_file_sink_needs_a_path():
    with pytest.raises(ValueError, match="needs a path"):
        sink.open_recording("linetracer-test", "file", None)


def test_none_sink_writes_nothing_and_loggers_accept_it(tmp_path):
    opened = sink.open_recording("linetracer-test", "none", tmp_path / "x.rrd")
    assert opened.stream is None and opened.path is None
    logger = TrainingView(opened.stream, 1, 1)
    logger.log_train_loss(0, 1.0, [1.0])
    logger.close()
    opened.close()
    assert list(tmp_path.iterdir()) == []


def _flush_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == sink.__name__ and "flush" in r.getMessage()]


def test_connect_streams_to_a_server_and_still_writes_the_file(rrd_dir, caplog):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = rr.RecordingStream("linetracer-test-server")
    url = server.serve_grpc(grpc_port=port)
    try:
        with sink.open_recording("linetracer-test", f"connect 127.0.0.1:{port}", rrd_dir / "live.rrd") as opened:
            opened.stream.send_columns("x", indexes=[rr.TimeColumn(paths.TIMELINE_STEP, sequence=np.arange(5))],
                                       columns=rr.Scalars.columns(scalars=np.arange(5.0)), strict=True)
        # Closing flushed every message to the server: a flush that times out (nothing listening, or a
        # server that never answers) is logged as a warning instead.
        assert _flush_warnings(caplog) == []
        assert url.endswith(f":{port}/proxy")
    finally:
        server.disconnect()
    assert_verified(rrd_dir / "live.rrd")
    assert read_recording(rrd_dir / "live.rrd").rows["x"] == 5


def test_verify_rejects_truncated_and_foreign_files(rrd_dir):
    good = rrd_dir / "good.rrd"
    with sink.open_recording("linetracer-test", "file", good) as opened:
        TrainingView(opened.stream, 1, 1).log_validation_loss(0, 1.0)
    assert sink.verify_rrd(good)[0]
    (rrd_dir / "cut.rrd").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    (rrd_dir / "text.rrd").write_text("not a recording")
    for name in ("cut.rrd", "text.rrd", "missing.rrd"):
        ok, message = sink.verify_rrd(rrd_dir / name)
        assert not ok and message, name


def test_spawn_starts_a_viewer_then_streams_to_its_port(rrd_dir, monkeypatch, caplog):
    # No display here: a gRPC server on a free port stands in for the viewer that rr.spawn would start.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    stand_in = rr.RecordingStream("linetracer-test-viewer")
    calls = []

    def fake_spawn(port: int, connect: bool) -> None:
        calls.append((port, connect))
        stand_in.serve_grpc(grpc_port=port)

    monkeypatch.setattr(sink, "DEFAULT_VIEWER_PORT", port)
    monkeypatch.setattr(sink.rr, "spawn", fake_spawn)
    try:
        with sink.open_recording("linetracer-test", "spawn", rrd_dir / "spawned.rrd") as opened:
            TrainingView(opened.stream, 1, 1).log_validation_loss(0, 1.0)
        assert _flush_warnings(caplog) == []  # it reached the stand-in's port: the flush completed
    finally:
        stand_in.disconnect()
    assert calls == [(port, False)]  # the stream, not rr.spawn, connects: the file sink stays beside it
    assert_verified(rrd_dir / "spawned.rrd")
