"""MT-AFA-PredNet: a PredNet whose generative units are mixed by the motor action, with a time constant
per layer (Zhong et al., "Encoding Longer-Term Contextual Information with Predictive Coding and
Ego-Motion", section 3; equation numbers below are the paper's).

Per layer l = 1..L (index 0..L-1 in code), with N generative units (GU) d = 1..N:

    X_l(t)   = i(t) at l = 1, MaxPool(ReLU(Conv(E_{l-1}(t)))) above                        (Eq 6)
    X^_l(t)  = ReLU(Conv(R_l(t))); at l = 1 the pixel head, in [0, 1]                      (Eq 7)
    E_l(t)   = [ReLU(X_l(t) - X^_l(t)); ReLU(X^_l(t) - X_l(t))]                            (Eq 8)
    R^d_l(t) = (1 - 1/tau_l) R^d_l(t-1)
               + (1/tau_l) ConvLSTM_d(E_l(t-1), R_l(t-1), DeConv(R_{l+1}(t)))               (Eq 9, 3)
    R_l(t)   = sum_d attention_d(a(t)) R^d_l(t),  attention(a) = softmax_d(W_l a + b_l)     (Eq 10, 5)

Eq 3 and 9 are printed garbled in the paper (R(t) on both sides); the leaky-integrator form above is the
MTRNN update they cite, and tau_l = 1 makes it a plain ConvLSTM step. Eq 4's extra normalisation is
dropped: the softmax of Eq 5 already sums to one. Each unit has its own ConvLSTM weights and cell state,
and all units of a layer read the same inputs, so one convolution computes the gates of all N units.

Time alignment. frames[:, k] = i_k; actions[:, k] = a_k, the wheel command executed between frames k and
k + 1. The prediction of frame t, X^_1(t), is made from R_1(t), which Eq 9 computes from E(t-1) (so from
frames up to t-1) and which Eq 10 mixes with attention(a_{t-1}): the action that moves the camera from
frame t-1 to frame t. One `step(i_k, a_k, state)` therefore
  1. scores the stored prediction of frame k: E_l(k) bottom-up (Eq 6-8), then
  2. updates top-down (l = L..1, since R_l needs R_{l+1} of the same time) to R(k+1) with attention(a_k)
     (Eq 9, 10, 5) and returns X^_1(k+1) (Eq 7), the prediction of frame k + 1.
The initial state is all zeros, so predictions[:, 0] = X^_1 of R_1 = 0, which the loss does not score.
`forward` runs exactly these two halves over a sequence, so stepping reproduces it.

Loss, as in PredNet (Lotter et al. 2017): sum_t w_t sum_l lambda_l mean(E_l(t)), with w_0 = 0 and equal w_t
after, lambda_l = ModelConfig.layer_loss_weights; by default (ModelConfig.pixel_loss = "squared") the frame
layer's term is the mean of the squared error units instead, the next-frame MSE. The paper states no loss
(Algorithm 1 only iterates "while error > threshold"). Two choices keep the upper layers alive, where
PredNet's loss let them collapse to constants (ModelConfig.detach_targets, target_bias; RECIPE.md):
an upper layer's term treats its target X_l as a constant (its gradient trains the prediction X^_l to
follow the target, and the target convolution learns only through what its errors do above and for the
pixel loss), and the target convolutions of Eq 6 have no bias, so X_l is zero where the errors below are,
and unit-norm filters, so that the targets' scale, which the loss no longer holds, stays that of the errors.

State across chunks: `forward(frames, actions, state)` continues from the `SequenceOutput.state` of a chunk
that ended at frames[:, 0], so training can run whole episodes in chunks (truncated BPTT, train/streams.py).
"""

import functools
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from model import native
from model.config import ModelConfig
from model.convs import MAX_UNROLLED_ENTRIES
from model.fused import Geometry, Parameters, SequenceFunction, State, Convs, run_sequence, step_once, trace_sequence
from model.interface import (SequenceOutput, StepInternals, check_sequence, error_units, init_pixel_head, pixel_head,
                             frame_term, sequence_loss, squared_pixel_error)


class PredNetState(NamedTuple):
    """Recurrent state at time t, per layer (bottom first). Unit tensors keep the N units side by side in
    the channel axis, unit d in channels [d C_l, (d + 1) C_l), so the step needs no reshapes; `internals`
    shows them as (B, N, C_l, h, w)."""

    unit_outputs: tuple[torch.Tensor, ...]
    """(B, N C_l, h, w) R^d_l(t), each unit's leaky output (Eq 9)."""
    cells: tuple[torch.Tensor, ...]
    """(B, N C_l, h, w) each unit's ConvLSTM cell state."""
    mixed: tuple[torch.Tensor, ...]
    """(B, C_l, h, w) R_l(t) (Eq 10)."""
    prediction: torch.Tensor
    """(B, C, H, W) X^_1(t), the prediction of the next frame to be scored."""


@functools.lru_cache(maxsize=None)
def _fixed_inverse_taus(taus: tuple[float, ...]) -> list[float]:
    """1 / tau per layer, rounded as a float32 tensor rounds it (what `inverse_taus` holds)."""
    return [float(torch.tensor(1.0 / tau, dtype=torch.float32)) for tau in taus]


class MTAFAPredNet(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        targets, units, k = config.target_channels, config.unit_channels, config.kernel_size
        num_layers, num_units = config.num_layers, config.num_units
        # Eq 6: layer l's target from the errors of layer l - 1.
        self.target_convs = nn.ModuleList(
            nn.Conv2d(2 * targets[l - 1], targets[l], k, padding=config.padding, bias=config.target_bias)
            for l in range(1, num_layers))
        # Eq 7: the prediction of each layer from its mixed R_l (at the bottom, the pixel head).
        self.prediction_convs = nn.ModuleList(
            nn.Conv2d(units[l], targets[l], k, padding=config.padding) for l in range(num_layers))
        # Eq 9: the gates (i, f, o, g) x N units x C_l from [E_l(t-1), R_l(t-1), DeConv(R_{l+1}(t))].
        self.gate_convs = nn.ModuleList(
            nn.Conv2d(2 * targets[l] + units[l] * (2 if l + 1 < num_layers else 1),
                      4 * num_units * units[l], k, padding=config.padding)
            for l in range(num_layers))
        # Eq 9's DeConv: kernel = stride = pool_size undoes the pooling exactly; it projects R_{l+1} to layer
        # l's unit channels, which keeps the gate convolution (the bulk of the step's arithmetic) small.
        self.deconvs = nn.ModuleList(
            nn.ConvTranspose2d(units[l + 1], units[l], config.pool_size, stride=config.pool_size)
            for l in range(num_layers - 1))
        # Eq 5: one linear score per layer and unit; the bias lets a stopped robot (a = 0) prefer a unit.
        self.attention = nn.Linear(config.action_dim, num_layers * num_units) if config.use_action else None
        self.register_buffer("layer_weights", torch.tensor(config.layer_loss_weights), persistent=False)
        if config.learn_taus:
            # tau_l = 1 + softplus(theta_l), theta_l starting where tau_l = config.taus[l].
            start = torch.tensor([max(tau - 1.0, 1e-3) for tau in config.taus])
            self.tau_logits = nn.Parameter(torch.log(torch.expm1(start)))
        self._step_cache: tuple | None = None  # (parameter versions, the convolutions `step` runs)
        init_pixel_head(config.head, self.prediction_convs[0])

    @property
    def name(self) -> str:
        if self.config.use_action:
            return "mtafa"
        return "prednet" if self.config.num_units == 1 else "mtafa_noaction"

    def init_state(self, batch: int, device: torch.device | None = None,
                   dtype: torch.dtype | None = None) -> PredNetState:
        reference = self.gate_convs[0].weight
        device = reference.device if device is None else device
        dtype = reference.dtype if dtype is None else dtype
        cfg = self.config
        units, mixed = [], []
        for l, channels in enumerate(cfg.unit_channels):
            shape = cfg.layer_shape(l)
            units.append(torch.zeros(batch, cfg.num_units * channels, *shape, device=device, dtype=dtype))
            mixed.append(torch.zeros(batch, channels, *shape, device=device, dtype=dtype))  # (B, C_l, h, w)
        no_frame = torch.zeros(batch, cfg.target_channels[0], *cfg.image_shape, device=device, dtype=dtype)
        prediction = self._pixel_prediction(mixed[0], no_frame)  # (B, C, H, W)
        return PredNetState(tuple(units), tuple(torch.zeros_like(u) for u in units), tuple(mixed), prediction)

    def forward(self, frames: torch.Tensor, actions: torch.Tensor, state: PredNetState | None = None) -> SequenceOutput:
        """frames (B, T, C, H, W) in [0, 1], actions (B, T, A) in rad/s -> predictions (B, T, C, H, W).

        `state` (default: the zero state) continues an earlier chunk: the `SequenceOutput.state` of a chunk
        that ended at frames[:, 0] of this one (consecutive chunks share one frame, scored once).

        Computed by model/fused.py, whose backward is written out, and with a graph on the CPU by its C twin,
        model/native.py (where a C compiler is found; `native.native_training(False)` turns it off);
        `forward_stepwise` is the same sequence as `step` after `step`, left to autograd (the readable form,
        and the one for gradients w.r.t. the frames)."""
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        if frames.requires_grad:
            return self.forward_stepwise(frames, actions, state)
        if state is None:
            state = self.init_state(frames.shape[0], frames.device, frames.dtype)
        attention = self._attention(actions)  # (B, T, L, N)
        params = self._fused_parameters()
        inv_tau = self.inverse_taus().to(frames.dtype)  # (L,)
        flat_state = [*state.unit_outputs, *state.cells, *state.mixed, state.prediction]
        L = cfg.num_layers
        if torch.is_grad_enabled():
            geometry = self._geometry
            if native.sequence_available(geometry, frames):
                outputs = native.NativeSequenceFunction.apply(geometry, self._native_lib_layers, cfg.image_shape,
                                                              frames, attention, inv_tau, *params.flat(), *flat_state)
            else:
                outputs = SequenceFunction.apply(geometry, frames, attention, inv_tau, *params.flat(), *flat_state)
            predictions, layer_errors, squared = outputs[:3]
            final = PredNetState(tuple(outputs[3:3 + L]), tuple(outputs[3 + L:3 + 2 * L]),
                                 tuple(outputs[3 + 2 * L:3 + 3 * L]), outputs[3 + 3 * L])
        else:
            predictions, layer_errors, squared, (units, cells, mixed, prediction) = run_sequence(
                self._geometry, frames, attention, inv_tau, params,
                State(list(state.unit_outputs), list(state.cells), list(state.mixed), state.prediction))
            final = PredNetState(tuple(units), tuple(cells), tuple(mixed), prediction)
        squared = frame_term(cfg.pixel_loss, predictions, frames, squared)
        return SequenceOutput(predictions=predictions, loss=sequence_loss(layer_errors, self.layer_weights, squared),
                              layer_errors=layer_errors, state=final)

    def forward_stepwise(self, frames: torch.Tensor, actions: torch.Tensor,
                         state: PredNetState | None = None) -> SequenceOutput:
        """`forward` as the two halves of `step`, one time step after another, for autograd."""
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        batch, steps = frames.shape[:2]
        if state is None:
            state = self.init_state(batch, frames.device, frames.dtype)
        attention = self._attention(actions)  # (B, T, L, N)
        weights = self._target_weights()
        predictions, layer_errors, pixel_squared = [], [], []
        for t, (frame, attention_t) in enumerate(zip(frames.unbind(1), attention.unbind(1))):
            predictions.append(state.prediction)
            errors, targets, upper_predictions = self._bottom_up(frame, state, weights)
            scored = errors
            if cfg.detach_targets:
                # An upper layer's loss term trains its prediction to follow its target, not the target to be
                # predictable: with the target's gradient, the cheapest way to shrink the term is a constant
                # target, which killed layers 2-3 (RECIPE.md). The target convolution still learns through the
                # errors it feeds the layers above and the ConvLSTMs (the pixel loss's path).
                scored = errors[:1] + [error_units(x.detach(), p) for x, p in zip(targets[1:], upper_predictions)]
            layer_errors.append(torch.stack([e.mean((1, 2, 3)) for e in scored], 1))  # (B, L)
            if cfg.pixel_loss == "squared":
                pixel_squared.append(squared_pixel_error(errors[0]))  # (B,)
            if t + 1 < steps:  # the update to T would predict a frame the sequence does not have
                state = self._top_down(frame, errors, attention_t, state)
        layer_errors = torch.stack(layer_errors, 1)  # (B, T, L)
        predictions = torch.stack(predictions, 1)  # (B, T, C, H, W)
        squared = frame_term(cfg.pixel_loss, predictions, frames,
                             torch.stack(pixel_squared, 1) if pixel_squared else None)  # (B, T)
        return SequenceOutput(predictions=predictions,
                              loss=sequence_loss(layer_errors, self.layer_weights, squared), layer_errors=layer_errors,
                              state=state)

    @torch.no_grad()
    def trace(self, frames: torch.Tensor, actions: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per layer, every step's R_l(t + 1) (B, T, C_l, h, w) and X_l(t) (B, T, A_l, h, w; the frame at the
        bottom) from the zero state: the `mixed` and `targets` that `step(..., return_internals=True)` returns
        step after step, at the cost of a forward."""
        traced, _ = self._trace(frames, actions)
        return traced.mixed, traced.targets

    def _trace(self, frames: torch.Tensor, actions: torch.Tensor):
        """(model/fused.py's `Trace` of the sequence from the zero state, the attention (B, T, L, N) it used)."""
        cfg = self.config
        check_sequence(frames, actions, cfg.target_channels[0], cfg.image_shape, cfg.action_dim)
        state = self.init_state(frames.shape[0], frames.device, frames.dtype)
        attention = self._attention(actions)
        return trace_sequence(self._geometry, frames, attention, self.inverse_taus(), self._fused_parameters(),
                              State(list(state.unit_outputs), list(state.cells), list(state.mixed),
                                    state.prediction)), attention

    @torch.no_grad()
    def trace_internals(self, frames: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, StepInternals]:
        """(predictions, internals): every step's prediction and internals from the zero state, as
        `step(..., return_internals=True)` returns them step after step, each with a time axis after the batch:
        the predictions (B, T, C, H, W) of frame t + 1, and per layer `unit_outputs` (B, T, N, C_l, h, w),
        `mixed` (B, T, C_l, h, w), `attention` (B, T, N) and `unit_images` (B, T, N, C_target_l, h, w);
        `errors` and `targets` are left empty. At the cost of a forward and one batched convolution per layer
        for the unit images."""
        traced, attention = self._trace(frames, actions)
        n = self.config.num_units
        unit_outputs, unit_images = [], []
        for l, flat in enumerate(traced.units):
            per_unit = flat.unflatten(2, (n, -1))  # (B, T, N, C_l, h, w)
            alone = per_unit.flatten(0, 2)  # (B T N, C_l, h, w): each unit as if it were the whole mixture
            if l == 0:
                image = self._pixel_prediction(alone, frames.flatten(0, 1).repeat_interleave(n, 0))
            else:
                image = F.relu(self.prediction_convs[l](alone))  # Eq 7
            unit_outputs.append(per_unit)
            unit_images.append(image.unflatten(0, per_unit.shape[:3]))
        internals = StepInternals(unit_outputs=unit_outputs, mixed=traced.mixed, attention=list(attention.unbind(2)),
                                  errors=[], targets=[], unit_images=unit_images)
        return traced.predictions, internals

    def inverse_taus(self) -> torch.Tensor:
        """(L,) 1 / tau_l, the share of the new ConvLSTM output Eq 9 takes each step (trained with learn_taus)."""
        if self.config.learn_taus:
            return 1.0 / (1.0 + F.softplus(self.tau_logits))
        return self.gate_convs[0].weight.new_tensor([1.0 / tau for tau in self.config.taus])

    def _step_inverse_taus(self) -> list[float]:
        """`inverse_taus` as floats for `step_once`: fixed ones from the config (rounded as the float32 tensor
        rounds them), so that a compiled step reads no tensor value; learned ones as they stand."""
        if self.config.learn_taus:
            return [float(v) for v in self.inverse_taus()]
        return _fixed_inverse_taus(tuple(self.config.taus))

    @property
    def taus(self) -> list[float]:
        """The time constants in use (learned ones as they stand)."""
        return [1.0 / float(v) for v in self.inverse_taus().detach()]

    def _step_convs(self) -> Convs:
        """The convolutions for `step_once`, rebuilt when a parameter changed (an optimiser step, a load): the
        unrolled matrices cost more than a step. Under torch.jit.trace they are built inside the trace, which
        torch.jit.freeze then folds into constants; torch.compile takes the ones the last eager step built."""
        if torch.compiler.is_compiling() and self._step_cache is not None:
            return self._step_cache[1]  # torch.compile: the matrices as constants (an eager step built them)
        if torch.jit.is_tracing() or torch.compiler.is_compiling():
            return Convs(self._geometry, self._fused_parameters(), self._layer_shapes, backward=False)
        versions = tuple((id(p), p._version) for p in self.parameters())
        if self._step_cache is None or self._step_cache[0] != versions:
            self._step_cache = (versions, Convs(self._geometry, self._fused_parameters(), self._layer_shapes,
                                                 backward=False))
        return self._step_cache[1]

    @property
    def _native_lib_layers(self) -> tuple[bool, ...]:
        """Per layer, whether model/native.py leaves the gate convolution to torch's kernels: where model/fused.py
        runs it as a library convolution, not as one unrolled matrix (the same size rule, model/convs.py)."""
        cfg = self.config
        flags = []
        for l, conv in enumerate(self.gate_convs):
            h, w = cfg.layer_shape(l)
            flags.append((h * w) ** 2 * conv.weight.shape[0] * conv.weight.shape[1] > MAX_UNROLLED_ENTRIES)
        return tuple(flags)

    @property
    def _layer_shapes(self) -> list[tuple[int, int]]:
        return [self.config.layer_shape(l) for l in range(self.config.num_layers)]

    @property
    def _geometry(self) -> Geometry:
        cfg = self.config
        return Geometry(num_layers=cfg.num_layers, num_units=cfg.num_units, unit_channels=cfg.unit_channels,
                        target_channels=cfg.target_channels, padding=cfg.padding, pool=cfg.pool_size, head=cfg.head,
                        detach_targets=cfg.detach_targets, leak_cell=cfg.leak == "cell",
                        exact_layers=tuple(tau == 1.0 and not cfg.learn_taus for tau in cfg.taus))

    def _fused_parameters(self) -> Parameters:
        return Parameters(
            target_weights=tuple(self._target_weights()),
            target_biases=tuple(conv.bias for conv in self.target_convs),
            prediction_weights=tuple(conv.weight for conv in self.prediction_convs),
            prediction_biases=tuple(conv.bias for conv in self.prediction_convs),
            gate_weights=tuple(conv.weight for conv in self.gate_convs),
            gate_biases=tuple(conv.bias for conv in self.gate_convs),
            deconv_weights=tuple(conv.weight for conv in self.deconvs),
            deconv_biases=tuple(conv.bias for conv in self.deconvs))

    def step(self, frame: torch.Tensor, action: torch.Tensor, state: PredNetState,
             return_internals: bool = False) -> tuple[torch.Tensor, PredNetState, StepInternals | None]:
        """Score `state.prediction` against `frame` (i_k), update with `action` (a_k) and return the
        prediction of frame k + 1 (B, C, H, W), the new state, and the internals if asked for.

        Without a graph and without internals (the online loop) the step runs model/fused.py's convolutions
        (`step_once`), the same arithmetic to float rounding; otherwise the equations below, for autograd."""
        if not return_internals and not torch.is_grad_enabled():
            prediction, new = step_once(self._geometry, self._step_convs(), frame, self._attention(action),
                                        self._step_inverse_taus(),
                                        State(list(state.unit_outputs), list(state.cells), list(state.mixed),
                                              state.prediction))
            return prediction, PredNetState(tuple(new.units), tuple(new.cells), tuple(new.mixed), prediction), None
        errors, targets, _ = self._bottom_up(frame, state, self._target_weights())
        attention = self._attention(action)  # (B, L, N)
        state = self._top_down(frame, errors, attention, state)
        internals = self._internals(frame, errors, targets, attention, state) if return_internals else None
        return state.prediction, state, internals

    def _attention(self, actions: torch.Tensor) -> torch.Tensor:
        """Eq 5: (..., A) -> (..., L, N) weights over the units, positive and summing to one."""
        shape = (*actions.shape[:-1], self.config.num_layers, self.config.num_units)
        if self.attention is None:
            return actions.new_full(shape, 1.0 / self.config.num_units)
        scaled = actions * self.config.action_scale  # (..., A), O(1) for the softmax
        scores = F.linear(scaled, self.attention.weight, self.attention.bias)  # (..., L N)
        return torch.softmax(scores.view(shape), -1)  # (..., L, N)

    def _target_weights(self) -> list[torch.Tensor]:
        """The filters of Eq 6's target convolutions, (C_l, 2 C_{l-1}, k, k) each, at unit norm per output
        channel with unit_norm_targets; computed once per sequence, not per step."""
        weights = [conv.weight for conv in self.target_convs]
        if not self.config.unit_norm_targets:
            return weights
        return [w / w.flatten(1).norm(dim=1).clamp_min(1e-12)[:, None, None, None] for w in weights]

    def _bottom_up(self, frame: torch.Tensor, state: PredNetState, weights: list[torch.Tensor]
                   ) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
        """Eq 6-8 at time k: the error units E_l(k) of every layer, the targets X_l(k) (the frame at the
        bottom) and the upper layers' predictions X^_l(k) (l >= 2); `weights` from `_target_weights`."""
        pad, pool = self.config.padding, self.config.pool_size
        errors = [error_units(frame, state.prediction)]  # (B, 2C, H, W)
        targets, predictions = [frame], []
        for l in range(1, self.config.num_layers):
            # F.conv2d on the modules' weights skips nn.Module.__call__: a tenth of the online step on CPU.
            conv = self.target_convs[l - 1]
            # Pooling before the ReLU gives the same maximum (ReLU is monotone) on a quarter of the values.
            target = F.conv2d(errors[-1], weights[l - 1], conv.bias, padding=pad)  # (B, C_l, 2h, 2w)
            target = F.relu(F.max_pool2d(target, pool))  # (B, C_l, h, w), Eq 6
            conv = self.prediction_convs[l]
            prediction = F.relu(F.conv2d(state.mixed[l], conv.weight, conv.bias, padding=pad))  # Eq 7
            errors.append(error_units(target, prediction))  # (B, 2 C_l, h, w), Eq 8
            targets.append(target)
            predictions.append(prediction)
        return errors, targets, predictions

    def _top_down(self, frame: torch.Tensor, errors: list[torch.Tensor], attention: torch.Tensor,
                  state: PredNetState) -> PredNetState:
        """Eq 9, 10 from time k to k + 1, top layer first; attention (B, L, N) is of a_k."""
        cfg = self.config
        pad, pool, num_units = cfg.padding, cfg.pool_size, cfg.num_units
        inv_tau = self.inverse_taus()  # (L,)
        units, cells, mixed = [None] * cfg.num_layers, [None] * cfg.num_layers, [None] * cfg.num_layers
        for l in reversed(range(cfg.num_layers)):
            inputs = [errors[l], state.mixed[l]]
            if l + 1 < cfg.num_layers:
                deconv = self.deconvs[l]
                upsampled = F.conv_transpose2d(mixed[l + 1], deconv.weight, deconv.bias, stride=pool)
                inputs.append(upsampled)  # (B, C_l, h, w)
            conv = self.gate_convs[l]
            gates = F.conv2d(torch.cat(inputs, 1), conv.weight, conv.bias, padding=pad)  # (B, 4 N C, h, w)
            # Channel blocks (i, f, o | g), each N x C: every unit is its own ConvLSTM, computed together.
            sigmoid_part, candidate = gates.split([3 * gates.shape[1] // 4, gates.shape[1] // 4], 1)
            in_gate, forget_gate, out_gate = torch.sigmoid(sigmoid_part).chunk(3, 1)  # (B, N C, h, w) each
            cells[l] = torch.addcmul(forget_gate * state.cells[l], in_gate, torch.tanh(candidate))
            exact = cfg.taus[l] == 1.0 and not cfg.learn_taus  # tau = 1 is skipped to stay exact
            if cfg.leak == "cell" and not exact:  # the multiple-timescale RNN's form: the cell leaks too
                cells[l] = torch.lerp(state.cells[l], cells[l], inv_tau[l])
            output = out_gate * torch.tanh(cells[l])  # (B, N C, h, w), the ConvLSTM outputs
            # Eq 9: lerp(old, new, 1/tau) = (1 - 1/tau) old + (1/tau) new
            units[l] = output if exact else torch.lerp(state.unit_outputs[l], output, inv_tau[l])
            batch, _, height, width = output.shape
            mixed[l] = torch.bmm(attention[:, l:l + 1], units[l].view(batch, num_units, -1))  # (B, 1, C h w), Eq 10
            mixed[l] = mixed[l].view(batch, -1, height, width)  # (B, C, h, w)
        prediction = self._pixel_prediction(mixed[0], frame)  # (B, C, H, W), Eq 7
        return PredNetState(tuple(units), tuple(cells), tuple(mixed), prediction)

    def _pixel_prediction(self, mixed_bottom: torch.Tensor, last_frame: torch.Tensor) -> torch.Tensor:
        """Eq 7 at the bottom: (B, C_1, H, W) R_1 -> (B, C, H, W) in [0, 1]."""
        conv = self.prediction_convs[0]
        output = F.conv2d(mixed_bottom, conv.weight, conv.bias, padding=self.config.padding)
        return pixel_head(self.config.head, output, last_frame)

    def _internals(self, frame: torch.Tensor, errors: list[torch.Tensor], targets: list[torch.Tensor],
                   attention: torch.Tensor, state: PredNetState) -> StepInternals:
        num_units = self.config.num_units
        unit_outputs, unit_images = [], []
        for l, flat in enumerate(state.unit_outputs):
            units = flat.unflatten(1, (num_units, -1))  # (B, N, C_l, h, w)
            alone = units.flatten(0, 1)  # (B N, C_l, h, w): each unit as if it were the whole mixture
            if l == 0:
                image = self._pixel_prediction(alone, frame.repeat_interleave(num_units, 0))
            else:
                image = F.relu(self.prediction_convs[l](alone))  # Eq 7
            unit_outputs.append(units)
            unit_images.append(image.unflatten(0, units.shape[:2]))  # (B, N, C_target, h, w)
        return StepInternals(unit_outputs=unit_outputs, mixed=list(state.mixed),
                             attention=list(attention.unbind(1)), errors=errors, targets=targets,
                             unit_images=unit_images)
