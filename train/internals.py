"""Model internals in one shape: `SequenceInternals`, one model stepped over one recorded window, as numpy.
Training's Rerun log (`train/rerun_log.py`), the report's analysis (`report/analysis.py`) and the live loop
(`live/online.py`) read the model's internals through this module, and ask it whether a model has layers.

Row k of `step_internals` is what `model.step(i_k, u_k, return_internals=True)` returns: the prediction of
frame k + 1 and the internals of the updated state (model/interface.py `StepInternals`); `frame_aligned`
shifts the rows by one so that row t lines up with frame t, as the sequence API's predictions do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from model import MTAFAPredNet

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

    @property
    def attention_stacked(self) -> np.ndarray:
        """(T, L, N): `attention` as one array."""
        return np.stack(self.attention, axis=1)

    @property
    def predicted_frames(self) -> np.ndarray:
        """(T, H, W): the predictions of a one-channel frame, without their channel axis."""
        return self.predictions[:, 0]

    def cut(self, steps: int) -> SequenceInternals:
        """The first `steps` rows."""
        return SequenceInternals(self.predictions[:steps], **{key: [m[:steps] for m in getattr(self, key)]
                                                             for key in LAYER_KEYS})


def has_layers(model: torch.nn.Module) -> bool:
    """Whether the model has PredNet's layers, each with its generative units, attention, R_l and targets X_l
    in its internals (mtafa, mtafa_noaction, prednet), rather than one flat state (copy_last, lstm,
    lstm_action, convlstm_action)."""
    return isinstance(model, MTAFAPredNet)


def layer_shape(model: torch.nn.Module) -> tuple[int, int]:
    """(layers, generative units per layer) of a model with layers; (0, 0) for a flat one."""
    return (model.config.num_layers, model.config.num_units) if has_layers(model) else (0, 0)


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
    if isinstance(model, MTAFAPredNet):  # the same rows from one fused pass (model/fused.py)
        predicted, internals = model.trace_internals(frames[:, :steps], actions[:, :steps])
        pred = predicted.cpu().numpy()
        stacked = {key: [v.cpu().numpy() for v in getattr(internals, key)] for key in LAYER_KEYS}
        return [SequenceInternals(pred[b], **{key: [v[b] for v in per_layer] for key, per_layer in stacked.items()})
                for b in range(batch)]
    return stepped_internals_batch(model, frames, actions, steps)


@torch.no_grad()
def stepped_internals_batch(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor,
                            steps: int | None = None) -> list[SequenceInternals]:
    """`step_internals_batch` by `model.step` after `model.step` (any model; the definition the fused pass of
    MT-AFA-PredNet is tested against)."""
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


@torch.no_grad()
def frame_aligned(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor) -> SequenceInternals:
    """`step_internals` of one window (1, T, C, H, W) with row t lined up with frame t: `predictions[t]`
    predicts frame t (row 0 from the initial state, zeros when a model keeps no prediction in it), and the
    internals of row t describe the state that predicts frame t (row 0, the empty initial state, repeats
    row 1's)."""
    stepped = step_internals(model, frames, actions)
    first = getattr(model.init_state(1, frames.device, frames.dtype), "prediction", None)
    first = np.zeros(frames.shape[2:], np.float32) if first is None else first[0].cpu().numpy()  # (C, H, W)
    shifted = {key: [np.concatenate([m[:1], m[:-1]]) for m in getattr(stepped, key)] for key in LAYER_KEYS}
    return SequenceInternals(np.concatenate([first[None], stepped.predictions[:-1]]), **shifted)


def representation_change(mixed: list[np.ndarray]) -> list[np.ndarray]:
    """Per layer, (T,) the mean absolute step-to-step change of R_l (T, C_l, h, w); NaN at t = 0."""
    return [np.concatenate([[np.nan], np.abs(np.diff(m, axis=0)).mean(axis=tuple(range(1, m.ndim)))])
            for m in mixed]
