"""What training sends to Rerun: torch in, numpy out to `viz.training_view`.

The run writes `RUN_DIR/train.rrd` by default (a resumed run writes `train.resume-STEP.rrd` with the
same recording id, so the viewer joins the parts). At `--log-every` steps, one fixed validation window
is stepped through the model with its internals: every unit's R^d_l, the image it generates, the
attention, and the step-to-step change of each layer's mixed representation R_l.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from train.config import TrainConfig
from train.internals import LAYER_KEYS, step_internals
from viz.sink import open_recording, read_sidecar, sidecar_path
from viz.training_view import TrainingView, training_blueprint

APPLICATION_ID = "linetracer-train"


@torch.no_grad()  # the initial state's prediction comes from trained parameters: numpy needs it detached
def sequence_internals(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor) -> dict:
    """Step one window (1, T, 1, H, W) through `model` and collect its internals as numpy, lined up
    with the frames: predictions[t] predicts frames[t] (the step API's output at t - 1), as in the
    sequence API."""
    stepped = step_internals(model, frames, actions)
    first = state_prediction(model, model.init_state(1), frames)
    out = {"predictions": np.concatenate([first[None], stepped.predictions[:-1]])}  # (T, 1, H, W)
    if stepped.attention:
        # Internals of step t describe the state that predicts frame t + 1: shift by one so index t
        # lines up with frames[t]; t = 0 (the empty initial state) repeats the first entry.
        for key in LAYER_KEYS:
            out[key] = [np.concatenate([m[:1], m[:-1]]) for m in getattr(stepped, key)]  # (T, ...)
        out["representation_change"] = [
            np.concatenate([[np.nan], np.abs(np.diff(m, axis=0)).mean(axis=tuple(range(1, m.ndim)))])
            for m in out["mixed"]
        ]
    return out


def state_prediction(model: torch.nn.Module, state, frames: torch.Tensor) -> np.ndarray:
    """The initial state's prediction of frame 0 (zeros when a model keeps none)."""
    prediction = getattr(state, "prediction", None)
    if prediction is None:
        return np.zeros(frames.shape[2:], dtype=np.float32)
    return prediction[0].cpu().numpy()


class TrainingLogger:
    """Training's Rerun recording; a no-op with `--rerun none`."""

    def __init__(self, sink, view: TrainingView | None, layered: bool) -> None:
        self.sink = sink
        self.viz = view
        self.layered = layered

    @classmethod
    def open(cls, cfg: TrainConfig, run_dir: Path, model: torch.nn.Module, resumed_at: int | None) -> TrainingLogger:
        if cfg.rerun.strip() == "none":
            return cls(None, None, False)
        layered = hasattr(model.config, "num_units") and model.name in ("mtafa", "prednet", "mtafa_noaction")
        num_layers = model.config.num_layers if layered else 1
        num_units = model.config.num_units if layered else 1
        path = run_dir / "train.rrd"
        recording_id = None
        if resumed_at is not None and path.exists():
            if sidecar_path(path).exists():
                recording_id = read_sidecar(path).get("recording_id")
            path = run_dir / f"train.resume-{resumed_at}.rrd"
        sink = open_recording(APPLICATION_ID, cfg.rerun, path, training_blueprint(num_layers, num_units),
                              recording_id=recording_id)
        return cls(sink, TrainingView(sink.stream, num_layers, num_units), layered)

    def log_train(self, step: int, loss: float, layer_errors: list[float]) -> None:
        if self.viz is not None:
            self.viz.log_train_loss(step, loss, layer_errors if self.layered else layer_errors[:1])

    def log_validation(self, step: int, loss: float, layer_errors: list[float]) -> None:
        if self.viz is not None:
            self.viz.log_validation_loss(step, loss, layer_errors if self.layered else layer_errors[:1])

    def log_activity(self, step: int, activity: dict) -> None:
        if self.viz is not None and self.layered:
            self.viz.log_activity(step, activity["temporal_std_ratio"], activity["constant_target_channels"])

    def log_sequence(self, step: int, model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor) -> None:
        if self.viz is None or not self.layered:
            return
        was_training = model.training
        model.eval()
        internals = sequence_internals(model, frames, actions)
        model.train(was_training)
        self.viz.log_validation_sequence(
            step, frames[0, :, 0].cpu().numpy(), internals["predictions"][:, 0], actions[0].cpu().numpy(),
            internals["attention"], internals["unit_outputs"], internals["unit_images"],
            internals["representation_change"],
        )

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()
        if self.sink is not None:
            self.sink.close()
