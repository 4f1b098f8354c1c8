"""Baselines in MTAFAPredNet's interface (forward / init_state / step, same output types and time alignment).

- `CopyLast`: predicts frame t = frame t-1, the bar every video predictor must clear.
- `LSTMPredictor`: one LSTM layer on flattened frames, the paper's baseline (Table 3), optionally with the
  scaled action as extra input.
- `ConvLSTMPredictor`: one ConvLSTM layer on the frame with the action tiled as input channels, the usual
  action-conditioned video predictor (as in Finn et al. 2016), sized like MT-AFA-PredNet: it has the
  action but neither the hierarchy nor the attention.
PredNet without the action is `MTAFAPredNet` with num_units = 1 and use_action = False, and the
capacity-matched no-action control `MTAFAPredNet` with N = 3 units mixed equally (`build_model`).
The flat baselines report one "layer": the pixel error units of Eq 8.
"""

from typing import NamedTuple

import torch
from torch import nn

from model.config import ModelConfig
from model.interface import (SequenceOutput, StepInternals, check_sequence, error_units, frame_term, init_pixel_head,
                             pixel_head, sequence_loss, squared_pixel_error)


class CopyLastState(NamedTuple):
    prediction: torch.Tensor
    """(B, C, H, W) the last frame seen (zeros before the first)."""


class ConvLSTMState(NamedTuple):
    hidden: torch.Tensor
    """(B, C, H, W) the ConvLSTM output."""
    cell: torch.Tensor
    """(B, C, H, W)."""
    prediction: torch.Tensor
    """(B, 1, H, W) the prediction of the next frame to be scored."""


class LSTMState(NamedTuple):
    hidden: torch.Tensor
    """(1, B, hidden) as nn.LSTM takes it."""
    cell: torch.Tensor
    """(1, B, hidden)."""
    prediction: torch.Tensor
    """(B, C, H, W) the prediction of the next frame to be scored."""


def _previous_frames(frames: torch.Tensor) -> torch.Tensor:
    """(B, T, C, H, W) -> the frame before each, zeros before the first (nothing seen yet)."""
    return torch.cat([torch.zeros_like(frames[:, :1]), frames[:, :-1]], 1)  # (B, T, C, H, W)


def _pixel_output(config: ModelConfig, frames: torch.Tensor, predictions: torch.Tensor,
                  layer_weights: torch.Tensor) -> SequenceOutput:
    """(B, T, C, H, W) twice -> the output with (B, T, 1) mean error units (Eq 8) and the loss of
    `config.pixel_loss`, as MTAFAPredNet's frame layer."""
    errors = error_units(frames.flatten(0, 1), predictions.flatten(0, 1))  # (B T, 2C, H, W)
    layer_errors = errors.mean((1, 2, 3)).view(*frames.shape[:2], 1)  # (B, T, 1)
    squared = squared_pixel_error(errors).view(frames.shape[:2]) if config.pixel_loss == "squared" else None
    squared = frame_term(config.pixel_loss, predictions, frames, squared)
    return SequenceOutput(predictions, sequence_loss(layer_errors, layer_weights, squared), layer_errors)


class CopyLast(nn.Module):
    name = "copy_last"

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.register_buffer("layer_weights", torch.tensor(config.layer_loss_weights[:1]), persistent=False)

    def init_state(self, batch: int, device: torch.device | None = None,
                   dtype: torch.dtype | None = None) -> CopyLastState:
        cfg = self.config
        return CopyLastState(torch.zeros(batch, cfg.target_channels[0], *cfg.image_shape, device=device, dtype=dtype))

    def forward(self, frames: torch.Tensor, actions: torch.Tensor,
                state: CopyLastState | None = None) -> SequenceOutput:
        """It has no parameters: its loss is a reference, not something to train."""
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        predictions = _previous_frames(frames)  # (B, T, C, H, W)
        if state is not None:
            predictions[:, 0] = state.prediction
        out = _pixel_output(cfg, frames, predictions, self.layer_weights)
        return SequenceOutput(out.predictions, out.loss, out.layer_errors, CopyLastState(frames[:, -2]))

    def step(self, frame: torch.Tensor, action: torch.Tensor, state: CopyLastState,
             return_internals: bool = False) -> tuple[torch.Tensor, CopyLastState, StepInternals | None]:
        internals = StepInternals(errors=[error_units(frame, state.prediction)]) if return_internals else None
        return frame, CopyLastState(frame), internals


class LSTMPredictor(nn.Module):
    """x_k = [i_k flattened, (action_scale a_k if use_action)] -> LSTM -> linear -> the prediction of i_{k+1},
    through the same pixel head as MTAFAPredNet."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        pixels = config.target_channels[0] * config.image_shape[0] * config.image_shape[1]
        inputs = pixels + (config.action_dim if config.use_action else 0)
        self.lstm = nn.LSTM(inputs, config.lstm_hidden, batch_first=True)
        self.readout = nn.Linear(config.lstm_hidden, pixels)
        self.register_buffer("layer_weights", torch.tensor(config.layer_loss_weights[:1]), persistent=False)
        init_pixel_head(config.head, self.readout)  # as MTAFAPredNet's

    @property
    def name(self) -> str:
        return "lstm_action" if self.config.use_action else "lstm"

    def init_state(self, batch: int, device: torch.device | None = None,
                   dtype: torch.dtype | None = None) -> LSTMState:
        reference = self.readout.weight
        device = reference.device if device is None else device
        dtype = reference.dtype if dtype is None else dtype
        cfg = self.config
        hidden = torch.zeros(1, batch, cfg.lstm_hidden, device=device, dtype=dtype)  # (1, B, hidden)
        no_frame = torch.zeros(batch, cfg.target_channels[0], *cfg.image_shape, device=device, dtype=dtype)
        return LSTMState(hidden, torch.zeros_like(hidden), self._predict(hidden[0], no_frame))

    def forward(self, frames: torch.Tensor, actions: torch.Tensor, state: LSTMState | None = None) -> SequenceOutput:
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        if state is None:
            state = self.init_state(frames.shape[0], frames.device, frames.dtype)
        hidden, (h_n, c_n) = self.lstm(self._inputs(frames[:, :-1], actions[:, :-1]),
                                       (state.hidden, state.cell))  # (B, T-1, hidden)
        predictions = self._predict(hidden, frames[:, :-1])  # (B, T-1, C, H, W) of frames 1..T-1
        predictions = torch.cat([state.prediction[:, None], predictions], 1)  # (B, T, C, H, W)
        out = _pixel_output(cfg, frames, predictions, self.layer_weights)
        return SequenceOutput(out.predictions, out.loss, out.layer_errors, LSTMState(h_n, c_n, predictions[:, -1]))

    def step(self, frame: torch.Tensor, action: torch.Tensor, state: LSTMState,
             return_internals: bool = False) -> tuple[torch.Tensor, LSTMState, StepInternals | None]:
        internals = StepInternals(errors=[error_units(frame, state.prediction)]) if return_internals else None
        output, (hidden, cell) = self.lstm(self._inputs(frame, action).unsqueeze(1), (state.hidden, state.cell))
        prediction = self._predict(output[:, 0], frame)  # (B, C, H, W)
        return prediction, LSTMState(hidden, cell, prediction), internals

    def _inputs(self, frames: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(..., C, H, W) and (..., A) -> (..., C H W [+ A])."""
        flat = frames.flatten(-3)  # (..., C H W)
        if not self.config.use_action:
            return flat
        return torch.cat([flat, actions * self.config.action_scale], -1)  # (..., C H W + A)

    def _predict(self, hidden: torch.Tensor, last_frames: torch.Tensor) -> torch.Tensor:
        """(..., hidden) -> (..., C, H, W) through the pixel head."""
        return pixel_head(self.config.head, self.readout(hidden).view(last_frames.shape), last_frames)


class ConvLSTMPredictor(nn.Module):
    """x_k = [i_k, action_scale a_k tiled over the image] -> ConvLSTM (convlstm_channels) -> 3x3 conv -> the
    prediction of i_{k+1}, through the same pixel head as MTAFAPredNet."""

    name = "convlstm_action"

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        channels, k = config.convlstm_channels, config.kernel_size
        inputs = config.target_channels[0] + config.action_dim
        self.gates = nn.Conv2d(inputs + channels, 4 * channels, k, padding=config.padding)
        self.readout = nn.Conv2d(channels, config.target_channels[0], k, padding=config.padding)
        self.register_buffer("layer_weights", torch.tensor(config.layer_loss_weights[:1]), persistent=False)
        init_pixel_head(config.head, self.readout)

    def init_state(self, batch: int, device: torch.device | None = None,
                   dtype: torch.dtype | None = None) -> ConvLSTMState:
        reference = self.readout.weight
        device = reference.device if device is None else device
        dtype = reference.dtype if dtype is None else dtype
        cfg = self.config
        hidden = torch.zeros(batch, cfg.convlstm_channels, *cfg.image_shape, device=device, dtype=dtype)
        no_frame = torch.zeros(batch, cfg.target_channels[0], *cfg.image_shape, device=device, dtype=dtype)
        return ConvLSTMState(hidden, torch.zeros_like(hidden), self._predict(hidden, no_frame))

    def forward(self, frames: torch.Tensor, actions: torch.Tensor,
                state: ConvLSTMState | None = None) -> SequenceOutput:
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        if state is None:
            state = self.init_state(frames.shape[0], frames.device, frames.dtype)
        predictions = [state.prediction]
        for t in range(frames.shape[1] - 1):
            state = self._update(frames[:, t], actions[:, t], state)
            predictions.append(state.prediction)
        out = _pixel_output(cfg, frames, torch.stack(predictions, 1), self.layer_weights)  # (B, T, C, H, W)
        return SequenceOutput(out.predictions, out.loss, out.layer_errors, state)

    def step(self, frame: torch.Tensor, action: torch.Tensor, state: ConvLSTMState,
             return_internals: bool = False) -> tuple[torch.Tensor, ConvLSTMState, StepInternals | None]:
        internals = StepInternals(errors=[error_units(frame, state.prediction)]) if return_internals else None
        state = self._update(frame, action, state)
        return state.prediction, state, internals

    def _update(self, frame: torch.Tensor, action: torch.Tensor, state: ConvLSTMState) -> ConvLSTMState:
        """(B, C, H, W) i_k and (B, A) a_k -> the state predicting i_{k+1}."""
        tiled = (action * self.config.action_scale)[:, :, None, None].expand(-1, -1, *frame.shape[-2:])  # (B, A, H, W)
        gates = self.gates(torch.cat([frame, tiled, state.hidden], 1))  # (B, 4 C, H, W)
        sigmoid_part, candidate = gates.split([3 * gates.shape[1] // 4, gates.shape[1] // 4], 1)
        in_gate, forget_gate, out_gate = torch.sigmoid(sigmoid_part).chunk(3, 1)  # (B, C, H, W) each
        cell = torch.addcmul(forget_gate * state.cell, in_gate, torch.tanh(candidate))
        hidden = out_gate * torch.tanh(cell)  # (B, C, H, W)
        return ConvLSTMState(hidden, cell, self._predict(hidden, frame))

    def _predict(self, hidden: torch.Tensor, last_frame: torch.Tensor) -> torch.Tensor:
        return pixel_head(self.config.head, self.readout(hidden), last_frame)
