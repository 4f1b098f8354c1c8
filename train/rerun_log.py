"""What training sends to Rerun, through the one training logger, `viz.TrainingView`: `open_view` opens the
run's recording, `log_sequence` steps one validation window through the model and hands the view its
internals as numpy (`train.internals.frame_aligned`).

The run writes `RUN_DIR/train.rrd` by default (a resumed run writes `train.resume-STEP.rrd` with the
same recording id, so the viewer joins the parts). At `--log-every` steps, one fixed validation window
is stepped through the model with its internals: every unit's R^d_l, the image it generates, the
attention, and the step-to-step change of each layer's mixed representation R_l.
"""

from __future__ import annotations

from pathlib import Path

import torch

from train.config import TrainConfig
from train.internals import frame_aligned, has_layers, layer_shape, representation_change
from viz.sink import open_recording, read_sidecar, sidecar_path
from viz.training_view import TrainingView, training_blueprint

APPLICATION_ID = "linetracer-train"


def open_view(cfg: TrainConfig, run_dir: Path, model: torch.nn.Module, resumed_at: int | None) -> TrainingView:
    """The run's training logger: a no-op with `--rerun none`."""
    layers, units = layer_shape(model)
    error_layers, internals = max(layers, 1), has_layers(model)  # a flat model's loss is its frame layer's
    if cfg.rerun.strip() == "none":
        return TrainingView(None, error_layers, max(units, 1), internals=internals)
    path = run_dir / "train.rrd"
    recording_id = None
    if resumed_at is not None and path.exists():
        if sidecar_path(path).exists():
            recording_id = read_sidecar(path).get("recording_id")
        path = run_dir / f"train.resume-{resumed_at}.rrd"
    sink = open_recording(APPLICATION_ID, cfg.rerun, path,
                          training_blueprint(error_layers, max(units, 1), internals=internals),
                          recording_id=recording_id)
    return TrainingView(sink, error_layers, max(units, 1), internals=internals)


@torch.no_grad()  # the initial state's prediction comes from trained parameters: numpy needs it detached
def log_sequence(view: TrainingView, step: int, model: torch.nn.Module, frames: torch.Tensor,
                 actions: torch.Tensor) -> None:
    """Step one window, frames (1, T, 1, H, W) and actions (1, T, A), through `model` in eval mode and log it."""
    if view.stream is None:
        return
    was_training = model.training
    model.eval()
    inside = frame_aligned(model, frames, actions)
    model.train(was_training)
    view.log_validation_sequence(
        step, frames[0, :, 0].cpu().numpy(), inside.predictions[:, 0], actions[0].cpu().numpy(), inside.attention,
        inside.unit_outputs, inside.unit_images, representation_change(inside.mixed) if inside.mixed else None,
    )
