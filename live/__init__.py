"""The closed loop with the predictor online: `linetracer-run`, sensor-delay compensation, the GUI overlay.

| module | what |
|---|---|
| `config` | `LiveConfig` (the command's flags), `LiveError` |
| `predictors` | which predictor runs: a checkpoint, `shipped_checkpoint()`, or copy_last |
| `online` | `OnlineModel` (the model's `step` on numpy frames, traced), online scores, latency histogram |
| `loop` | `drive`: the control loop, delay and compensation, `LoopResult` |
| `policy` | the controller or a Gymnasium policy `module:callable` |
| `gui` | the predicted pixels drawn on PyBullet's floor |
| `cli` | `main(argv)` / `run(cfg)` |

    from live import LiveConfig, run
    metrics = run(LiveConfig(model="copy_last", steps=500, out=Path("runs/live"), rerun="none"))
"""

from live.cli import main, run
from live.config import LiveConfig, LiveError
from live.loop import LoopResult, drive
from live.predictors import shipped_checkpoint
from live.online import FrameScore, LatencyHistogram, OnlineModel

__all__ = ["FrameScore", "LatencyHistogram", "LiveConfig", "LiveError", "LoopResult", "OnlineModel", "drive", "main",
           "run", "shipped_checkpoint"]
