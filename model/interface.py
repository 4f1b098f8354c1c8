"""What every predictor in `model/` returns, and the pieces of the PredNet loss they share.

Time alignment, common to all models: `frames[:, k]` is frame i_k and `actions[:, k]` the command u_k
executed between frames k and k + 1. `predictions[:, t]` is the prediction of frame t from frames[:, :t]
and actions[:, :t]; `predictions[:, 0]` comes from the initial state and is not scored by the loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class SequenceOutput:
    predictions: torch.Tensor
    """(B, T, C, H, W) probabilities in [0, 1]; [:, t] predicts frames[:, t]."""
    loss: torch.Tensor
    """Scalar: the model's training loss (for the PredNet models, all layers weighted)."""
    layer_errors: torch.Tensor
    """(B, T, L) unweighted mean error units per layer and time (Eq 8); L = 1 for the flat baselines."""
    state: Any = None
    """The state after the sequence, whose prediction is of frames[:, -1] (the last frame is scored but
    not yet used to update): passed to the next `forward` with that chunk starting at the same frame, it
    continues the sequence exactly (truncated backpropagation through time, train/streams.py)."""

    @property
    def frame_error(self) -> torch.Tensor:
        """Scalar: the scored (t >= 1) mean bottom-layer error, defined alike for every model. It is half the
        mean absolute pixel error, since one of the two error populations of Eq 8 is always zero."""
        return self.layer_errors[:, 1:, 0].mean()


@dataclass(frozen=True)
class StepInternals:
    """Per-layer lists (bottom first) from one `step`, for Figures 5-7. `errors` are E_l(k) of the frame just
    scored; the other entries belong to the updated state at time k + 1."""

    unit_outputs: list[torch.Tensor] = field(default_factory=list)
    """(B, N, C_l, h, w) each generative unit's output R^d_l (Eq 9)."""
    mixed: list[torch.Tensor] = field(default_factory=list)
    """(B, C_l, h, w) the attention-weighted sum R_l (Eq 10)."""
    attention: list[torch.Tensor] = field(default_factory=list)
    """(B, N) attention weights over the units (Eq 5)."""
    errors: list[torch.Tensor] = field(default_factory=list)
    """(B, 2 * C_target_l, h, w) error units E_l (Eq 8)."""
    targets: list[torch.Tensor] = field(default_factory=list)
    """(B, C_target_l, h, w) the targets X_l (Eq 6) of the frame just scored; at the bottom the frame."""
    unit_images: list[torch.Tensor] = field(default_factory=list)
    """(B, N, C_target_l, h, w) the prediction each unit alone would generate (Eq 7 on R^d_l); at the bottom
    through the model's pixel head, so it is an image in [0, 1]."""


def error_units(target: torch.Tensor, prediction: torch.Tensor) -> torch.Tensor:
    """Eq 8: [ReLU(X - X-hat); ReLU(X-hat - X)] along the channel axis."""
    difference = target - prediction  # (B, C, h, w)
    return F.relu(torch.cat([difference, -difference], 1))  # (B, 2C, h, w)


# The logit the residual head gives an unchanged pixel: the untrained model predicts the last frame with
# probability 0.99, copy-last-frame up to that confidence.
LAST_FRAME_LOGIT = math.log(0.99 / 0.01)


# Where the direct head's bias starts: the middle of the clamp's range.
DIRECT_HEAD_BIAS = 0.5


def init_pixel_head(head: str, readout: nn.Module) -> None:
    """Start the layer whose output `pixel_head` saturates. Residual: zero, so that the untrained model is
    copy-last-frame, the bar to clear. Direct: PyTorch's weights and a bias of DIRECT_HEAD_BIAS, so that every
    pixel starts inside the clamp, where it passes the gradient. With PyTorch's bias (uniform within
    1/sqrt(fan-in)) 6 of 20 seeds of each of the table1 and wide presets predicted 0 at every pixel of 600
    frames from the start, and a dead head gets no gradient to leave it: the wide preset's seed 2 predicted 0
    for 8000 steps (assets/model/RECIPE.md, runs 34 and 46)."""
    if head == "residual":
        nn.init.zeros_(readout.weight)
        nn.init.zeros_(readout.bias)
    else:
        nn.init.constant_(readout.bias, DIRECT_HEAD_BIAS)


def pixel_head(head: str, output: torch.Tensor, last_frame: torch.Tensor) -> torch.Tensor:
    """The bottom-layer prediction, saturated to the pixel range [0, 1].

    "direct": clamp(output, 0, 1), Eq 7's f(Conv(R_1)) with PredNet's SatLU (ReLU, then the saturation).
    "residual": sigmoid(output + g (2 last_frame - 1)), g = LAST_FRAME_LOGIT: the last frame plus a learned
    change, in logit space. Each saturation is the one that trains (bench/model.py --heads, synthetic lines):
    the clamp version of the residual, clamp(last_frame + output, 0, 1), never leaves copy-last-frame, since
    every unchanged pixel drifts past its bound, where the clamp passes no gradient, and a change can then
    never be pushed back across it; a sigmoid on the direct head stalls at the blank frame."""
    if head == "residual":
        return torch.sigmoid(torch.add(output, last_frame, alpha=2 * LAST_FRAME_LOGIT) - LAST_FRAME_LOGIT)
    return torch.clamp(output, 0.0, 1.0)


def squared_pixel_error(pixel_errors: torch.Tensor) -> torch.Tensor:
    """(B, 2C, H, W) error units E_1 of the frame -> (B,) mean squared pixel error: with E = [ReLU(d);
    ReLU(-d)] (Eq 8), one of each pair is zero, so sum_channels E^2 = sum d^2."""
    return pixel_errors.square().mean((1, 2, 3)) * 2  # (B,)


def pixel_cross_entropy(predictions: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """(B, T, C, H, W) predictions in [0, 1] and frames -> (B, T) mean binary cross-entropy of the pixels
    (ModelConfig.pixel_loss = "cross_entropy"; torch bounds each log below by -100)."""
    return F.binary_cross_entropy(predictions, frames, reduction="none").mean((2, 3, 4))


def pixel_score(pixel_loss: str, predictions: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """The mean over every pixel of `predictions` against `frames` (any equal shapes): the cross-entropy for
    ModelConfig.pixel_loss = "cross_entropy", else the squared error (train/trainer.py's open-loop frames)."""
    if pixel_loss == "cross_entropy":
        return F.binary_cross_entropy(predictions, frames)
    return (predictions - frames).square().mean()


def frame_term(pixel_loss: str, predictions: torch.Tensor, frames: torch.Tensor,
               squared: torch.Tensor | None) -> torch.Tensor | None:
    """The frame layer's per-frame loss term (B, T) that replaces its mean error units in `sequence_loss`:
    the squared pixel error `squared` (B, T), the cross-entropy, or None (PredNet's mean error units)."""
    if pixel_loss == "squared":
        return squared
    if pixel_loss == "cross_entropy":
        return pixel_cross_entropy(predictions, frames)
    return None


def sequence_loss(layer_errors: torch.Tensor, layer_weights: torch.Tensor,
                  pixel_squared: torch.Tensor | None = None) -> torch.Tensor:
    """PredNet's loss: sum_t w_t sum_l lambda_l mean(E_l(t)), averaged over the batch. w_0 = 0 because the
    first prediction comes from the empty initial state; the other steps share equal weight, so the scale
    does not depend on T. `pixel_squared` (B, T), the frame term of ModelConfig.pixel_loss ("squared": the mean
    squared pixel error; "cross_entropy": `pixel_cross_entropy`; `frame_term`), replaces the frame layer's mean
    error units."""
    terms = layer_errors[:, 1:]  # (B, T-1, L)
    if pixel_squared is not None:
        terms = torch.cat([pixel_squared[:, 1:, None], terms[..., 1:]], -1)  # (B, T-1, L)
    return (terms * layer_weights).sum(-1).mean()


def carry_state(state: Any, fresh: Any, restart: torch.Tensor) -> Any:
    """A batch of states where rows with `restart` (B,) bool are replaced by `fresh` (an `init_state`),
    the others kept, all detached from the graphs that made them (the cut of truncated BPTT; a fresh state's
    prediction is never scored)."""
    if isinstance(state, torch.Tensor):
        keep = (~restart).view(-1, *([1] * (state.dim() - 1)))
        if state.dim() >= 2 and state.shape[0] != restart.shape[0]:  # nn.LSTM's (1, B, hidden)
            keep = (~restart).view(1, -1, *([1] * (state.dim() - 2)))
        return torch.where(keep, state.detach(), fresh.detach())
    carried = [carry_state(s, f, restart) for s, f in zip(state, fresh)]
    return type(state)(*carried) if hasattr(state, "_fields") else type(state)(carried)  # NamedTuple or tuple


@torch.no_grad()
def states_along(model: Any, frames: torch.Tensor, actions: torch.Tensor, steps: list[int],
                 keep: Callable[[int, Any], Any] | None = None) -> tuple[torch.Tensor, list]:
    """A sequence model's predictions over frames (B, T, C, H, W) and actions (B, T, A) from the zero state, and
    per step k of `steps` (increasing, 0 < k < T) `keep(k, S(k))` (default: the state S(k) itself), where S(k)
    has seen frames < k and predicts frame k. One pass of `model(frames, actions, state)` in chunks ending at the
    steps (consecutive chunks share a frame, predicted once), so any model of `model/` serves; `keep` lets a
    caller hold only the rows it needs."""
    chunks, kept, state, at = [], [], None, 0
    for k in steps:
        out = model(frames[:, at:k + 1], actions[:, at:k + 1], state)
        chunks.append(out.predictions if state is None else out.predictions[:, 1:])
        state, at = out.state, k
        kept.append(state if keep is None else keep(k, state))
    if state is None or at < frames.shape[1] - 1:
        out = model(frames[:, at:], actions[:, at:], state)
        chunks.append(out.predictions if state is None else out.predictions[:, 1:])
    return torch.cat(chunks, 1), kept


def batch_dims(model: Any) -> Any:
    """Where each tensor of `model`'s state keeps its batch (the state's structure with an int per tensor): the
    dimension in which `init_state(1)` and `init_state(2)` differ (0, but 1 for nn.LSTM's (1, B, hidden))."""
    def dims(one, two):
        if isinstance(one, torch.Tensor):
            return next(d for d, (a, b) in enumerate(zip(one.shape, two.shape)) if a != b)
        return [dims(a, b) for a, b in zip(one, two)]
    return dims(model.init_state(1), model.init_state(2))


def concat_states(states: list, dims: Any) -> Any:
    """Several states (of any batch sizes) as one batch, in order; `dims` from `batch_dims`."""
    first = states[0]
    if isinstance(first, torch.Tensor):
        return torch.cat(states, dims)
    values = [concat_states([s[i] for s in states], dims[i]) for i in range(len(first))]
    return type(first)(*values) if hasattr(first, "_fields") else type(first)(values)


def detached(state: Any) -> Any:
    """The state with every tensor detached from the graph that made it (NamedTuples, tuples, lists)."""
    if isinstance(state, torch.Tensor):
        return state.detach()
    entries = [detached(s) for s in state]
    return type(state)(*entries) if hasattr(state, "_fields") else type(state)(entries)


@dataclass(frozen=True)
class StateSpec:
    """The structure of a model's recurrent state, so the state can travel as a flat list of tensors
    (what `torch.jit.trace` takes and returns): `kind` is the NamedTuple class, tuple or list, `children`
    one spec per entry, `None` where the entry is a tensor. Written out here because torch's pytree is
    private (`torch.utils._pytree`) and changes between releases."""

    kind: type
    children: tuple[StateSpec | None, ...]


def flatten_state(state) -> tuple[list[torch.Tensor], StateSpec | None]:
    """The tensors of `state` (NamedTuples, tuples and lists of tensors, nested), depth first, and its spec."""
    if isinstance(state, torch.Tensor):
        return [state], None
    if not isinstance(state, (tuple, list)):
        raise TypeError(f"a model state holds tensors in NamedTuples, tuples and lists, got {type(state).__name__}")
    leaves: list[torch.Tensor] = []
    children = []
    for entry in state:
        entry_leaves, entry_spec = flatten_state(entry)
        leaves += entry_leaves
        children.append(entry_spec)
    return leaves, StateSpec(type(state), tuple(children))


def unflatten_state(leaves: list[torch.Tensor] | tuple[torch.Tensor, ...], spec: StateSpec | None):
    """The state `flatten_state` took apart: `leaves` in its order, rebuilt as `spec` says."""
    remaining = iter(leaves)
    state = _rebuild(remaining, spec)
    if next(remaining, None) is not None:
        raise ValueError(f"unflatten_state: more tensors than the state's spec holds ({len(leaves)} given)")
    return state


def _rebuild(leaves, spec: StateSpec | None):
    if spec is None:
        leaf = next(leaves, None)
        if leaf is None:
            raise ValueError("unflatten_state: fewer tensors than the state's spec holds")
        return leaf
    entries = [_rebuild(leaves, child) for child in spec.children]
    return spec.kind(*entries) if hasattr(spec.kind, "_fields") else spec.kind(entries)  # NamedTuple or tuple


def check_sequence(frames: torch.Tensor, actions: torch.Tensor, image_channels: int, image_shape: tuple[int, int],
                   action_dim: int) -> None:
    """Clear errors for the shapes `forward` expects, instead of a convolution's complaint."""
    expected = (image_channels, *image_shape)
    if frames.dim() != 5 or tuple(frames.shape[2:]) != expected:
        raise ValueError(f"frames must be (B, T, {', '.join(map(str, expected))}), got {tuple(frames.shape)}")
    if frames.shape[1] < 2:
        raise ValueError(f"a sequence needs T >= 2 frames (the first is not scored), got T={frames.shape[1]}")
    if actions.dim() != 3 or actions.shape[:2] != frames.shape[:2] or actions.shape[2] != action_dim:
        raise ValueError(f"actions must be (B, T, {action_dim}) with frames' B, T, got {tuple(actions.shape)}")
