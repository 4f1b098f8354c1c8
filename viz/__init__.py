"""Rerun logging for linetracer: plain numpy arrays and Python numbers in, `send_columns` out.

| module | what |
|---|---|
| `paths` | timeline names and entity paths (the only place they are spelled) |
| `sink` | where a recording goes (file / spawn / connect / none), the version sidecar, `verify_rrd` |
| `images` | grey levels, the hit/miss/false-alarm overlay, batched image logging |
| `map_view` | the top-down map: track, car, path, camera footprint, pixels on the floor |
| `blueprints` | blueprint pieces and colours shared by the layouts |
| `dataset_view` | one recorded episode (`log_episode`, `dataset_blueprint`) |
| `training_view` | losses and validation sequences (`TrainingView`, `training_blueprint`) |
| `live_view` | the closed loop (`LiveLogger`, `live_blueprint`) |

Typical use::

    from viz import open_recording, TrainingView, training_blueprint
    sink = open_recording("linetracer-train", cfg.rerun, run_dir / "train.rrd", training_blueprint(3, 3))
    view = TrainingView(sink.stream, num_layers=3, num_units=3)
    ...
    view.close()
    sink.close()
"""

from viz.dataset_view import dataset_blueprint, log_episode
from viz.images import diff_overlay
from viz.live_view import LiveLogConfig, LiveLogger, live_blueprint
from viz.sink import RERUN_SDK_VERSION, RerunSink, SinkSpec, open_recording, parse_sink, read_sidecar, verify_rrd
from viz.training_view import TrainingView, training_blueprint

__all__ = [
    "RERUN_SDK_VERSION",
    "LiveLogConfig",
    "LiveLogger",
    "RerunSink",
    "SinkSpec",
    "TrainingView",
    "dataset_blueprint",
    "diff_overlay",
    "live_blueprint",
    "log_episode",
    "open_recording",
    "parse_sink",
    "read_sidecar",
    "training_blueprint",
    "verify_rrd",
]
