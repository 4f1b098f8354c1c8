"""One model stepped over one recorded window with its internals: the step shared by training's Rerun
log (`train/rerun_log.py`) and the report's analysis (`report/analysis.py`).

Row k is what `model.step(i_k, u_k, return_internals=True)` returns: the prediction of frame k + 1 and
the internals of the updated state (model/interface.py `StepInternals`). Callers that line rows up with
frames (the Rerun log) shift by one themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

LAYER_KEYS = ("unit_outputs", "mixed", "attention", "unit_images")
"""The `StepInternals` entries kept, each a per-layer list."""


@dataclass
class SequenceInternals:
    """(T, ...) numpy arrays; layer lists bottom first, empty for models without layers (copy_last, lstm)."""

    predictions: np.ndarray
    """(T, C, H, W): row k predicts frame k + 1."""
    unit_outputs: list[np.ndarray] = field(default_factory=list)
    """R^d_l (T, N, C_l, h, w), Eq 9."""
    mixed: list[np.ndarray] = field(default_factory=list)
    """R_l (T, C_l, h, w), Eq 10."""
    attention: list[np.ndarray] = field(default_factory=list)
    """(T, N) per layer, Eq 5."""
    unit_images: list[np.ndarray] = field(default_factory=list)
    """(T, N, C_target_l, h, w): the image each unit alone generates (Eq 7)."""


@torch.no_grad()
def step_internals(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor,
                   steps: int | None = None) -> SequenceInternals:
    """Step `model` from its initial state over frames (1, T, C, H, W) and actions (1, T, A), the first
    `steps` of them (default: all), collecting batch row 0 of every step's prediction and internals."""
    return step_internals_batch(model, frames[:1], actions[:1], steps)[0]


@torch.no_grad()
def step_internals_batch(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor,
                         steps: int | None = None) -> list[SequenceInternals]:
    """`step_internals` of B sequences at once, frames (B, T, C, H, W) and actions (B, T, A): one
    `SequenceInternals` per row (the rows never mix, so each equals its own run at batch 1)."""
    steps = frames.shape[1] if steps is None else min(steps, frames.shape[1])
    batch = frames.shape[0]
    state = model.init_state(batch)
    predictions: list[np.ndarray] = []
    layers: dict[str, list[list[np.ndarray]]] = {key: [] for key in LAYER_KEYS}
    for k in range(steps):
        prediction, state, internals = model.step(frames[:, k], actions[:, k], state, return_internals=True)
        predictions.append(prediction.cpu().numpy())  # (B, C, H, W)
        if internals is None or not internals.attention:
            continue
        for key, per_layer in layers.items():
            values = getattr(internals, key)
            if not per_layer:
                per_layer.extend([] for _ in values)
            for layer, value in enumerate(values):
                per_layer[layer].append(value.cpu().numpy())  # (B, ...)
    stacked = {key: [np.stack(rows, 1) for rows in per_layer] for key, per_layer in layers.items()}  # (B, T, ...)
    pred = np.stack(predictions, 1)  # (B, T, C, H, W)
    return [SequenceInternals(pred[b], **{key: [v[b] for v in per_layer] for key, per_layer in stacked.items()})
            for b in range(batch)]
