"""MT-AFA-PredNet over a whole sequence with its backward pass written out: training's fast path.

`MTAFAPredNet.forward` computes Eq 5-10 over T steps. Left to autograd, every step records some 150 small
operations on 8x12, 4x6 and 2x3 maps, and on a CPU core their fixed costs (the graph's bookkeeping, a library
convolution call per small convolution, one weight-gradient convolution per weight per step) outweigh the
arithmetic (`linetracer-bench train` measures it). Here the forward runs without a graph and keeps what the
backward needs; the backward walks the steps in reverse with the chain rule of each equation and computes
every weight's gradient once, for all T steps together, at the end (model/convs.py holds the convolutions).
The same equations and loss: the same predictions and gradients to float rounding (tests/model/test_fused.py
checks every preset and option against autograd through `MTAFAPredNet.forward_stepwise`).

Layout as in model/mtafa.py: NCHW, unit d of layer l in channels [d C_l, (d + 1) C_l), the gates of all N units
in blocks (i, f, o | g) of N C_l channels. Per step t, S_t = (R^d_l, cells, R_l, X^_1) is the state that
predicts frame t; the bottom-up pass scores it on frame t (E_l(t), Eq 6-8) and the top-down pass makes S_{t+1}
(Eq 9, 10, 5, 7). The last step is scored only, so the final state is S_{T-1}.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch

from model.convs import KernelConv, make_conv, make_deconv
from model.interface import LAST_FRAME_LOGIT

_aten = torch.ops.aten


@dataclass(frozen=True)
class Geometry:
    """What the passes need to know of a `ModelConfig` (hashable, no tensors)."""

    num_layers: int
    num_units: int
    unit_channels: tuple[int, ...]
    target_channels: tuple[int, ...]
    padding: int
    pool: int
    head: str
    detach_targets: bool
    leak_cell: bool
    """The multiple-timescale RNN's form (ModelConfig.leak = "cell"): the cell leaks too."""
    exact_layers: tuple[bool, ...]
    """Layers whose tau is exactly 1 and not learned: R^d = the ConvLSTM output (no lerp, as `step`)."""


class Parameters(NamedTuple):
    """The convolution weights and biases as the modules hold them; the target entries from layer 2 on."""

    target_weights: tuple[torch.Tensor, ...]
    target_biases: tuple[torch.Tensor | None, ...]
    prediction_weights: tuple[torch.Tensor, ...]
    prediction_biases: tuple[torch.Tensor, ...]
    gate_weights: tuple[torch.Tensor, ...]
    gate_biases: tuple[torch.Tensor, ...]
    deconv_weights: tuple[torch.Tensor, ...]
    deconv_biases: tuple[torch.Tensor, ...]

    def flat(self) -> list[torch.Tensor | None]:
        return [t for group in self for t in group]

    @staticmethod
    def count(num_layers: int) -> int:
        return 8 * num_layers - 4

    @staticmethod
    def unflat(num_layers: int, flat) -> Parameters:
        L = num_layers
        groups, at = [], 0
        for size in (L - 1, L - 1, L, L, L, L, L - 1, L - 1):
            groups.append(tuple(flat[at:at + size]))
            at += size
        return Parameters(*groups)


class State(NamedTuple):
    """The recurrent state as lists per layer (model/mtafa.py `PredNetState`'s tensors)."""

    units: list
    cells: list
    mixed: list
    prediction: torch.Tensor


def candidate_scale(channels: int, like: torch.Tensor) -> torch.Tensor:
    """(4 N C,) 1 for the i, f, o blocks of the gates, 2 for the candidate block g."""
    kept = 3 * channels // 4
    return torch.cat([like.new_ones(kept), like.new_full((channels - kept,), 2.0)])  # out of place: a traced
    # step folds it into a constant


# Below this many elements (the online step's batch of 1) one call of torch's tanh costs less than four calls.
_SMALL = 4096


def _tanh(x: torch.Tensor) -> torch.Tensor:
    """tanh(x) = 2 sigmoid(2 x) - 1: a third of torch.tanh's time on a CPU core, equal to float rounding."""
    if x.numel() < _SMALL:
        return x.tanh()
    return torch.mul(x, 2).sigmoid_().mul_(2).sub_(1)


def _pixel_head(head: str, logits: torch.Tensor, last_frame: torch.Tensor) -> torch.Tensor:
    """model/interface.py `pixel_head`, the same arithmetic."""
    if head == "residual":
        return torch.sigmoid(torch.add(logits, last_frame, alpha=2 * LAST_FRAME_LOGIT) - LAST_FRAME_LOGIT)
    return torch.clamp(logits, 0.0, 1.0)


def _error_units_into(target: torch.Tensor, prediction: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """Eq 8 written into `out` (B, 2C, h, w): [ReLU(X - X^); ReLU(X^ - X)]."""
    channels = target.shape[1]
    torch.sub(target, prediction, out=out[:, :channels])
    torch.sub(prediction, target, out=out[:, channels:])
    return out.clamp_min_(0)


def _rows(buffer: torch.Tensor, t: int, batch: int) -> torch.Tensor:
    """Step t's (B, ...) rows of a (T B, ...) time buffer."""
    return buffer[t * batch:(t + 1) * batch]


class Convs:
    """A pass's convolutions (model/convs.py) per layer. The gates' forward weights have the candidate block
    doubled: one sigmoid over all four blocks then gives tanh(g) as 2 sigmoid(2 g) - 1 (torch's tanh costs
    several sigmoids on a CPU core)."""

    def __init__(self, g: Geometry, p: Parameters, shapes: list[tuple[int, int]], backward: bool) -> None:
        L, pad = g.num_layers, g.padding
        self.target = [make_conv(p.target_weights[l - 1], p.target_biases[l - 1], shapes[l - 1], pad,
                                 backward=backward) for l in range(1, L)]
        self.prediction = [make_conv(p.prediction_weights[l], p.prediction_biases[l], shapes[l], pad,
                                     backward=backward) for l in range(L)]
        self.gate = []
        for l in range(L):
            weight, bias = p.gate_weights[l], p.gate_biases[l]
            scale = candidate_scale(weight.shape[0], weight)
            self.gate.append(make_conv(weight, bias, shapes[l], pad, forward_weight=weight * scale[:, None, None, None],
                                       forward_bias=bias * scale, backward=backward))
        self.deconv = [make_deconv(p.deconv_weights[l], p.deconv_biases[l], shapes[l + 1], g.pool, backward=backward)
                       for l in range(L - 1)]


class _Layers(NamedTuple):
    """What one step's bottom-up pass computed, per layer (index 0 = the frame's layer)."""

    errors: list  # E_l(t) (B, 2 A_l, h, w)
    targets: list  # X_l(t), None at l = 0
    upper_predictions: list  # X^_l(t), None at l = 0
    pooled_from: list  # the target convolution's output before the pooling, None at l = 0
    pool_indices: list


def _bottom_up(g: Geometry, convs: Convs, frame: torch.Tensor, prediction: torch.Tensor, mixed: list,
               error_slots: list | None = None) -> _Layers:
    """Eq 6-8 at step t: S_t's predictions scored on frame t; E_l written into `error_slots` where given."""
    L, pool = g.num_layers, g.pool
    out = _Layers([None] * L, [None] * L, [None] * L, [None] * L, [None] * L)

    def slot(l, like, channels):
        return error_slots[l] if error_slots is not None else like.new_empty(like.shape[0], channels, *like.shape[2:])

    out.errors[0] = below = _error_units_into(frame, prediction, slot(0, frame, 2 * frame.shape[1]))
    for l in range(1, L):
        pre = convs.target[l - 1](below)  # (B, A_l, 2h, 2w)
        pooled, indices = _aten.max_pool2d_with_indices(pre, [pool, pool], [pool, pool])
        target = pooled.clamp_min_(0)  # (B, A_l, h, w), Eq 6 (the ReLU after the pooling: the same maximum)
        upper = convs.prediction[l](mixed[l]).clamp_min_(0)  # Eq 7
        out.errors[l] = below = _error_units_into(target, upper, slot(l, target, 2 * target.shape[1]))
        out.targets[l], out.upper_predictions[l], out.pooled_from[l], out.pool_indices[l] = target, upper, pre, indices
    return out


class _Update(NamedTuple):
    """What one step's top-down pass computed, per layer, and the new state's units, cells and mixed."""

    units: list
    cells: list
    mixed: list
    gate_inputs: list  # [E_l, R_l(t), DeConv(R_{l+1}(t+1))] (B, Cin, h, w)
    sigmoids: list  # sigmoid of the gates (i, f, o) and of 2 g, (B, 4 N C, h, w)
    candidates: list  # tanh(g) (B, N C, h, w)
    cell_tanh: list
    outputs: list  # the ConvLSTM outputs, before Eq 9's leak


def _top_down(g: Geometry, convs: Convs, errors: list, state_units: list, state_cells: list, state_mixed: list,
              attention: torch.Tensor, inv_tau: list[float], gate_slots: list | None = None) -> _Update:
    """Eq 9, 10, 5 from S_t to S_{t+1}, the top layer first; attention (B, L, N) of a_t. The gate inputs are
    written into `gate_slots` where given."""
    L, N = g.num_layers, g.num_units
    batch = errors[0].shape[0]
    out = _Update([None] * L, [None] * L, [None] * L, [None] * L, [None] * L, [None] * L, [None] * L, [None] * L)
    for l in reversed(range(L)):
        parts = [errors[l], state_mixed[l]]
        if l + 1 < L:
            parts.append(convs.deconv[l](out.mixed[l + 1]))
        gate = convs.gate[l]
        if gate_slots is None:
            gate_input = torch.cat(parts, 1)
        elif gate_slots[l].is_contiguous():
            gate_input = torch.cat(parts, 1, out=gate_slots[l])
        else:  # a channels-last slot: each part written into its channels
            gate_input, at = gate_slots[l], 0
            for part in parts:
                gate_input[:, at:at + part.shape[1]].copy_(part)
                at += part.shape[1]
        # (B, 4 N C, h, w): sigmoid(i, f, o) and sigmoid(2 g), the candidate block's weights doubled
        if isinstance(gate, KernelConv):
            sigmoid = gate.raw(gate_input).sigmoid_().contiguous()
        else:
            sigmoid = gate(gate_input).sigmoid_()
        in_gate, forget_gate, out_gate, doubled = sigmoid.chunk(4, 1)
        candidate = torch.mul(doubled, 2).sub_(1)  # tanh(g)
        cell = torch.addcmul(forget_gate * state_cells[l], in_gate, candidate)
        if g.leak_cell and not g.exact_layers[l]:
            cell = torch.lerp(state_cells[l], cell, inv_tau[l])
        cell_tanh = _tanh(cell)
        output = out_gate * cell_tanh  # (B, N C, h, w), the ConvLSTM outputs
        unit = output if g.exact_layers[l] else torch.lerp(state_units[l], output, inv_tau[l])  # Eq 9
        # Eq 10: (B, 1, N) x (B, N, C h w) -> (B, C, h, w)
        out.mixed[l] = torch.bmm(attention[:, l:l + 1], unit.view(batch, N, -1)).view(batch, -1, *unit.shape[2:])
        out.units[l], out.cells[l], out.gate_inputs[l], out.sigmoids[l] = unit, cell, gate_input, sigmoid
        out.candidates[l], out.cell_tanh[l], out.outputs[l] = candidate, cell_tanh, output
    return out


def _layer_shapes(g: Geometry, image_shape) -> list[tuple[int, int]]:
    shapes = [tuple(image_shape)]
    for _ in range(1, g.num_layers):
        shapes.append((shapes[-1][0] // g.pool, shapes[-1][1] // g.pool))
    return shapes


class _Forward:
    """One pass over a sequence without a graph; with `keep`, everything the backward reads (the gate inputs
    in a time buffer, which the weight gradient reads whole as one batch of T B)."""

    def __init__(self, g: Geometry, frames: torch.Tensor, attention: torch.Tensor, inv_tau: list[float],
                 p: Parameters, state: State, keep: bool, record: bool = False) -> None:
        L = g.num_layers
        batch, steps = frames.shape[:2]
        self.steps, self.batch = steps, batch
        self.shapes = shapes = _layer_shapes(g, frames.shape[-2:])
        self.convs = convs = Convs(g, p, shapes, backward=keep)
        units, cells, mixed, prediction = list(state.units), list(state.cells), list(state.mixed), state.prediction
        # E_l(t) of every step, (T B, 2 A_l, h, w).
        self.errors = [frames.new_empty(steps * batch, 2 * g.target_channels[l], *shapes[l]) for l in range(L)]
        top_down_steps = steps - 1

        def per_step():
            return [[None] * steps for _ in range(L)]

        if keep:
            self.gate_inputs = [convs.gate[l].buffer(top_down_steps, batch, frames) for l in range(L)]
            self.targets, self.upper_predictions = per_step(), per_step()
            self.pooled_from, self.pool_indices = per_step(), per_step()
            self.sigmoids, self.candidates, self.cell_tanh, self.outputs = per_step(), per_step(), per_step(), per_step()
            self.pixel_logits, self.next_predictions = [None] * steps, [None] * steps
            # S_t's units, cells and mixed for t = 0..T-1.
            self.units, self.cells, self.mixed = [[u] for u in units], [[c] for c in cells], [[m] for m in mixed]
        # With `record`, every step's R^d_l(t + 1), R_l(t + 1), X_l(t) and prediction of frame t + 1, as `step`
        # returns them (the last step updated too).
        self.recorded_mixed, self.recorded_targets = [[] for _ in range(L)], [[] for _ in range(L)]
        self.recorded_units, self.recorded_predictions = [[] for _ in range(L)], []
        predictions = frames.new_empty(batch, steps, *frames.shape[2:])  # (B, T, C, H, W)
        for t in range(steps):
            frame = frames[:, t]  # (B, C, H, W)
            predictions[:, t] = prediction
            scored = _bottom_up(g, convs, frame, prediction, mixed, [_rows(e, t, batch) for e in self.errors])
            if keep:
                for name in ("targets", "upper_predictions", "pooled_from", "pool_indices"):
                    for l, value in enumerate(getattr(scored, name)):
                        getattr(self, name)[l][t] = value
            if record:
                for l in range(L):
                    self.recorded_targets[l].append(frame if l == 0 else scored.targets[l])
            if t + 1 == steps and not record:
                break
            slots = [_rows(buffer, t, batch) for buffer in self.gate_inputs] if keep else None
            update = _top_down(g, convs, scored.errors, units, cells, mixed, attention[:, t], inv_tau, slots)
            units, cells, mixed = update.units, update.cells, update.mixed
            if record:
                for l in range(L):
                    self.recorded_mixed[l].append(mixed[l])
                    self.recorded_units[l].append(units[l])
            logits = convs.prediction[0](mixed[0])
            prediction = _pixel_head(g.head, logits, frame)  # Eq 7
            if record:
                self.recorded_predictions.append(prediction)
                if t + 1 == steps:
                    break
            if keep:
                for name in ("sigmoids", "candidates", "cell_tanh", "outputs"):
                    for l, value in enumerate(getattr(update, name)):
                        getattr(self, name)[l][t] = value
                self.pixel_logits[t], self.next_predictions[t] = logits, prediction
                for l in range(L):
                    self.units[l].append(units[l])
                    self.cells[l].append(cells[l])
                    self.mixed[l].append(mixed[l])
        self.predictions = predictions
        # (B, T, L): each layer's mean error units (an upper layer's term has this value detached or not), and
        # (B, T) the mean squared pixel error.
        means = [e.view(steps, batch, -1).mean(-1) for e in self.errors]
        self.layer_errors = torch.stack(means, -1).transpose(0, 1)
        self.squared = self.errors[0].view(steps, batch, -1).square().mean(-1).t() * 2
        self.final = State(units, cells, mixed, prediction)


def step_once(g: Geometry, convs: Convs, frame: torch.Tensor, attention: torch.Tensor, inv_tau: list[float],
              state: State) -> tuple[torch.Tensor, State]:
    """One `MTAFAPredNet.step` without a graph: score S_t on frame t (B, C, H, W), update with attention (B, L, N)
    of a_t, and return the prediction of frame t + 1 and S_{t+1}."""
    scored = _bottom_up(g, convs, frame, state.prediction, state.mixed)
    update = _top_down(g, convs, scored.errors, state.units, state.cells, state.mixed, attention, inv_tau)
    prediction = _pixel_head(g.head, convs.prediction[0](update.mixed[0]), frame)  # Eq 7
    return prediction, State(update.units, update.cells, update.mixed, prediction)


class Trace(NamedTuple):
    """Every step of a sequence as `step(..., return_internals=True)` returns it step after step, per layer
    (B, T, ...): R^d_l(t + 1) `units` (N C_l channels), R_l(t + 1) `mixed`, X_l(t) `targets` (the frame at
    l = 1); and `predictions` (B, T, C, H, W) of frame t + 1."""

    units: list[torch.Tensor]
    mixed: list[torch.Tensor]
    targets: list[torch.Tensor]
    predictions: torch.Tensor


def trace_sequence(g: Geometry, frames: torch.Tensor, attention: torch.Tensor, inv_tau: torch.Tensor,
                   params: Parameters, state: State) -> Trace:
    """The `Trace` of a sequence, without a graph."""
    with torch.no_grad():
        run = _Forward(g, frames, attention, [float(v) for v in inv_tau.tolist()], params, state, keep=False,
                       record=True)
    return Trace([torch.stack(u, 1) for u in run.recorded_units], [torch.stack(m, 1) for m in run.recorded_mixed],
                 [torch.stack(x, 1) for x in run.recorded_targets], torch.stack(run.recorded_predictions, 1))


def run_sequence(g: Geometry, frames: torch.Tensor, attention: torch.Tensor, inv_tau: torch.Tensor,
                 params: Parameters, state: State) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, State]:
    """The forward alone, without a graph: (predictions (B, T, C, H, W), layer errors (B, T, L), squared pixel
    errors (B, T), the final state)."""
    with torch.no_grad():
        run = _Forward(g, frames, attention, [float(v) for v in inv_tau.tolist()], params, state, keep=False)
    return run.predictions, run.layer_errors, run.squared, run.final


class SequenceFunction(torch.autograd.Function):
    """`run_sequence` as one node of autograd's graph. Inputs after `geometry`: frames (B, T, C, H, W),
    attention (B, T, L, N), inv_tau (L,) = 1 / tau_l, the flat `Parameters`, the initial state flat (units L,
    cells L, mixed L, prediction). Outputs: predictions, layer errors (B, T, L; with `detach_targets` an upper
    layer's term sees its target as a constant), squared pixel errors (B, T), the final state flat."""

    @staticmethod
    def forward(ctx, g: Geometry, frames, attention, inv_tau, *rest):
        L = g.num_layers
        count = Parameters.count(L)
        params = Parameters.unflat(L, rest[:count])
        flat = rest[count:]
        state = State(list(flat[:L]), list(flat[L:2 * L]), list(flat[2 * L:3 * L]), flat[3 * L])
        inv = [float(v) for v in inv_tau.tolist()]
        run = _Forward(g, frames, attention, inv, params, state, keep=True)
        final = run.final
        outputs = (run.predictions, run.layer_errors, run.squared, *final.units, *final.cells, *final.mixed,
                   final.prediction)
        # The pass keeps no reference to what it returns, only detached aliases: an output held by its own graph
        # node is a reference cycle through C++ that is never freed (and every step's buffers with it).
        run.predictions = run.layer_errors = run.squared = run.final = None
        _detach_references(vars(run), {id(x) for x in outputs})
        ctx.g, ctx.run, ctx.params, ctx.inv = g, run, params, inv
        ctx.save_for_backward(attention)
        ctx.set_materialize_grads(False)  # an output nothing used arrives as None, and its chain is skipped
        return outputs

    @staticmethod
    def backward(ctx, grad_predictions, grad_layer_errors, grad_squared, *grad_final):
        (attention,) = ctx.saved_tensors
        back = _Backward(ctx.g, ctx.run, ctx.inv, attention, grad_predictions, grad_layer_errors, grad_squared,
                         grad_final, ctx.needs_input_grad[2], ctx.needs_input_grad[3])
        grads = back.weight_grads()
        state = back.state_grads
        return (None, None, back.grad_attention, back.grad_inv_tau, *grads, *state.units, *state.cells,
                *state.mixed, state.prediction)


def _detach_references(container, ids: set[int]) -> None:
    """Replace, in a dict or nested lists, every tensor whose id is in `ids` by its detached alias."""
    items = container.items() if isinstance(container, dict) else enumerate(container)
    for key, value in list(items):
        if isinstance(value, torch.Tensor) and id(value) in ids:
            container[key] = value.detach()
        elif isinstance(value, list):
            _detach_references(value, ids)


def _add(total: torch.Tensor | None, term: torch.Tensor | None) -> torch.Tensor | None:
    """total + term where either may be None (no gradient); `total` is ours to add into."""
    if term is None:
        return total
    return term if total is None else total.add_(term)


def _owned(grad: torch.Tensor | None) -> torch.Tensor | None:
    """A copy of an incoming gradient, ours to add into."""
    return None if grad is None else grad.clone(memory_format=torch.contiguous_format)


class _Backward:
    """The reverse walk over the steps of a kept `_Forward`, from the output gradients. Each convolution's
    output gradient is kept per step in a time buffer for `weight_grads`."""

    def __init__(self, g: Geometry, run: _Forward, inv: list[float], attention: torch.Tensor, grad_predictions,
                 grad_layer_errors, grad_squared, grad_final, want_attention: bool, want_inv_tau: bool) -> None:
        L, N, pool, steps, batch = g.num_layers, g.num_units, g.pool, run.steps, run.batch
        self.g, self.run = g, run
        convs = run.convs
        top_down_steps = steps - 1
        # Output gradients per convolution and step; every step writes its rows, or zeroes them.
        self.gate_grads = [convs.gate[l].buffer(top_down_steps, batch, attention, output=True) for l in range(L)]
        self.deconv_grads = [convs.deconv[l].buffer(top_down_steps, batch, attention, output=True)
                             for l in range(L - 1)]
        self.pixel_grads = convs.prediction[0].buffer(top_down_steps, batch, attention, output=True)
        self.upper_grads = [None] + [convs.prediction[l].buffer(steps, batch, attention, output=True)
                                     for l in range(1, L)]
        self.target_grads = [None] + [convs.target[l - 1].buffer(steps, batch, attention, output=True)
                                      for l in range(1, L)]
        self.grad_attention = torch.zeros_like(attention) if want_attention else None
        grad_inv_tau = [0.0] * L
        # Gradients of S_{t+1} while step t is undone; they start as those of the final state S_{T-1}.
        grad_units = [_owned(x) for x in grad_final[:L]]
        grad_cells = [_owned(x) for x in grad_final[L:2 * L]]
        grad_mixed = [_owned(x) for x in grad_final[2 * L:3 * L]]
        grad_prediction = _owned(grad_final[3 * L])
        error_numel = [run.errors[l][0].numel() for l in range(L)]
        for t in reversed(range(steps)):
            grad_errors = [None] * L
            if t + 1 < steps:
                # Undo the top-down pass t -> t + 1, whose outputs are S_{t+1}.
                pixel_rows = _rows(self.pixel_grads, t, batch)
                if grad_prediction is not None:
                    logits = run.pixel_logits[t]
                    if g.head == "residual":
                        _aten.sigmoid_backward.grad_input(grad_prediction, run.next_predictions[t], grad_input=pixel_rows)
                    else:  # clamp(logits, 0, 1) passes the gradient where 0 <= logits <= 1, as autograd's does
                        torch.mul(grad_prediction, (logits >= 0) & (logits <= 1), out=pixel_rows)
                    grad_mixed[0] = _add(grad_mixed[0], convs.prediction[0].input_grad(pixel_rows))
                else:
                    pixel_rows.zero_()
                prev_units, prev_cells, prev_mixed = [None] * L, [None] * L, [None] * L
                for l in range(L):
                    unit = run.units[l][t + 1]  # (B, N C, h, w)
                    grad_unit = grad_units[l]
                    if grad_mixed[l] is not None:
                        # Eq 10, R_l = sum_d a_d R^d_l: unit d gets a_d of R_l's gradient, and a_d the sum of R^d_l
                        # times it.
                        flat = grad_mixed[l].reshape(batch, 1, -1)  # (B, 1, C h w)
                        spread = torch.bmm(attention[:, t, l, :, None], flat).view_as(unit)
                        grad_unit = spread if grad_unit is None else grad_unit.add_(spread)
                        if self.grad_attention is not None:
                            self.grad_attention[:, t, l] = torch.bmm(unit.view(batch, N, -1), flat.transpose(1, 2))[..., 0]
                    grad_cell = grad_cells[l]
                    gate_rows = _rows(self.gate_grads[l], t, batch)
                    if grad_unit is None and grad_cell is None:
                        gate_rows.zero_()
                        if l + 1 < L:
                            _rows(self.deconv_grads[l], t, batch).zero_()
                        continue
                    sigmoid, candidate, cell_tanh = run.sigmoids[l][t], run.candidates[l][t], run.cell_tanh[l][t]
                    in_gate, forget_gate, out_gate, _ = sigmoid.chunk(4, 1)
                    grad_output = grad_unit
                    if grad_unit is not None and not g.exact_layers[l]:  # Eq 9: lerp(R^d(t), h, 1/tau)
                        grad_output = grad_unit * inv[l]
                        if want_inv_tau:
                            grad_inv_tau[l] += float((grad_unit * (run.outputs[l][t] - run.units[l][t])).sum())
                        prev_units[l] = grad_unit.mul_(1 - inv[l])
                    # The pre-activations' gradients, for the module's weights (g not doubled): blocks i, f, o, g.
                    gates_grad = gate_rows if gate_rows.is_contiguous() else torch.empty_like(sigmoid)
                    gi, gf, go, gg = gates_grad.chunk(4, 1)
                    if grad_output is not None:
                        torch.mul(grad_output, cell_tanh, out=go)
                        through = _aten.tanh_backward(grad_output * out_gate, cell_tanh)
                        grad_cell = through if grad_cell is None else grad_cell.add_(through)
                    else:
                        go.zero_()
                    cell_prev = run.cells[l][t]
                    if g.leak_cell and not g.exact_layers[l]:
                        # c' = (1 - a) c + a (f c + i g): the gates see a of the gradient, c also 1 - a of it.
                        if want_inv_tau:
                            updated = torch.addcmul(forget_gate * cell_prev, in_gate, candidate)  # f c + i g
                            grad_inv_tau[l] += float((grad_cell * (updated - cell_prev)).sum())
                        leaked = grad_cell * (1 - inv[l])
                        grad_cell = grad_cell.mul_(inv[l])
                    else:
                        leaked = None
                    torch.mul(grad_cell, cell_prev, out=gf)
                    torch.mul(grad_cell, candidate, out=gi)
                    torch.mul(grad_cell, in_gate, out=gg)
                    prev_cells[l] = grad_cell.mul_(forget_gate) if leaked is None else leaked.addcmul_(grad_cell, forget_gate)
                    sigmoid_part = gates_grad[:, :3 * candidate.shape[1]]
                    _aten.sigmoid_backward.grad_input(sigmoid_part, sigmoid[:, :sigmoid_part.shape[1]],
                                                      grad_input=sigmoid_part)
                    _aten.tanh_backward.grad_input(gg, candidate, grad_input=gg)
                    if gates_grad is not gate_rows:
                        gate_rows.copy_(gates_grad)
                    grad_input = convs.gate[l].input_grad(gate_rows)  # (B, Cin, h, w)
                    e_channels, c_channels = 2 * g.target_channels[l], g.unit_channels[l]
                    grad_errors[l] = grad_input[:, :e_channels]
                    prev_mixed[l] = grad_input[:, e_channels:e_channels + c_channels]
                    if l + 1 < L:
                        deconv_rows = _rows(self.deconv_grads[l], t, batch)
                        deconv_rows.copy_(grad_input[:, e_channels + c_channels:])
                        grad_mixed[l + 1] = _add(grad_mixed[l + 1], convs.deconv[l].input_grad(deconv_rows))
                grad_units, grad_cells, grad_mixed, grad_prediction = prev_units, prev_cells, prev_mixed, None
            # Undo the bottom-up pass of step t (Eq 6-8) and its loss terms; the gradients become S_t's.
            for l in reversed(range(L)):
                errors = _rows(run.errors[l], t, batch)
                channels = errors.shape[1] // 2
                positive, negative = errors[:, :channels], errors[:, channels:]
                grad = grad_errors[l]
                if l == 0:
                    # The frame layer's own terms: its mean error units and its mean squared error.
                    if grad_layer_errors is not None:
                        term = (grad_layer_errors[:, t, 0] / error_numel[0]).view(-1, 1, 1, 1).expand_as(errors)
                        grad = term.clone() if grad is None else grad + term
                    if grad_squared is not None:
                        term = errors * (grad_squared[:, t] * (4 / error_numel[0])).view(-1, 1, 1, 1)
                        grad = term if grad is None else grad + term
                    if grad is not None:
                        # E_1 = [ReLU(i - X^_1); ReLU(X^_1 - i)]: only the prediction carries a gradient.
                        grad_p = (_aten.threshold_backward(grad[:, channels:], negative, 0)
                                  - _aten.threshold_backward(grad[:, :channels], positive, 0))
                        grad_prediction = _add(grad_prediction, grad_p)
                    if grad_predictions is not None:
                        grad_prediction = _add(grad_prediction, _owned(grad_predictions[:, t]))
                    continue
                grad_target = grad_upper = None
                if grad is not None:
                    # d E_l / d X_l; X^_l's is its negative.
                    grad_target = (_aten.threshold_backward(grad[:, :channels], positive, 0)
                                   - _aten.threshold_backward(grad[:, channels:], negative, 0))
                    grad_upper = -grad_target
                if grad_layer_errors is not None:
                    # The term mean([ReLU(X - X^); ReLU(X^ - X)]) = mean|X - X^|: d/dX^ = sign(X^ - X) / numel.
                    scale = (grad_layer_errors[:, t, l] / error_numel[l]).view(-1, 1, 1, 1)
                    term = torch.sign(negative - positive).mul_(scale)
                    grad_upper = term if grad_upper is None else grad_upper.add_(term)
                    if not g.detach_targets:
                        grad_target = -term if grad_target is None else grad_target.sub_(term)
                upper_rows = _rows(self.upper_grads[l], t, batch)
                if grad_upper is not None:  # X^_l = ReLU(conv)
                    _aten.threshold_backward.grad_input(grad_upper, run.upper_predictions[l][t], 0, grad_input=upper_rows)
                    grad_mixed[l] = _add(grad_mixed[l], convs.prediction[l].input_grad(upper_rows))
                else:
                    upper_rows.zero_()
                target_rows = _rows(self.target_grads[l], t, batch)
                if grad_target is not None:
                    grad_pooled = _aten.threshold_backward(grad_target, run.targets[l][t], 0)  # X_l = ReLU(pool)
                    target_rows.copy_(_aten.max_pool2d_with_indices_backward(
                        grad_pooled, run.pooled_from[l][t], [pool, pool], [pool, pool], [0, 0], [1, 1], False,
                        run.pool_indices[l][t]))
                    below = convs.target[l - 1].input_grad(target_rows)
                    grad_errors[l - 1] = below if grad_errors[l - 1] is None else grad_errors[l - 1] + below
                else:
                    target_rows.zero_()
        self.state_grads = State(grad_units, grad_cells, grad_mixed, grad_prediction)
        self.grad_inv_tau = attention.new_tensor(grad_inv_tau) if want_inv_tau else None

    def weight_grads(self) -> list[torch.Tensor | None]:
        """Every weight's gradient from one call over all steps (T B as the batch), flat as `Parameters`."""
        run, L = self.run, self.g.num_layers
        convs = run.convs

        def stacked(history: list[torch.Tensor]) -> torch.Tensor:
            return torch.cat(history)  # (T B, C, h, w)

        targets = [convs.target[l - 1].weight_grad(run.errors[l - 1], self.target_grads[l]) for l in range(1, L)]
        # Layer 1's prediction weights serve the pixel head (on S_{t+1}'s R_1); the others the upper predictions
        # of the bottom-up pass (on S_t's R_l).
        predictions = [convs.prediction[0].weight_grad(stacked(run.mixed[0][1:]), self.pixel_grads)]
        predictions += [convs.prediction[l].weight_grad(stacked(run.mixed[l]), self.upper_grads[l])
                        for l in range(1, L)]
        gates = [convs.gate[l].weight_grad(run.gate_inputs[l], self.gate_grads[l]) for l in range(L)]
        deconvs = [convs.deconv[l].weight_grad(stacked(run.mixed[l + 1][1:]), self.deconv_grads[l])
                   for l in range(L - 1)]
        return Parameters(tuple(w for w, _ in targets), tuple(b for _, b in targets),
                          tuple(w for w, _ in predictions), tuple(b for _, b in predictions),
                          tuple(w for w, _ in gates), tuple(b for _, b in gates),
                          tuple(w for w, _ in deconvs), tuple(b for _, b in deconvs)).flat()
