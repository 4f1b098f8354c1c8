"""A predictor in the control loop: `OnlineModel` wraps `model.step` for numpy frames and commands (compiled
where it can be: MT-AFA-PredNet's C step, live/native.py, else a TorchScript trace), `FrameScore` scores
predictions as their frames arrive (with the scorer and the open-loop rollout of `linetracer-eval`,
train/scoring.py), `LatencyHistogram` keeps per-step latencies in constant memory.

Time alignment (`model.interface`): `step(i_k, u_k)` scores the stored prediction of frame k and returns
the prediction of frame k + 1, so the prediction made at step k is scored at step k + 1 against i_{k+1},
exactly the pair `model(frames, actions).predictions[:, k + 1]` scores offline.
"""

from __future__ import annotations

import logging
import math
import time
import warnings

import numpy as np
import torch

from live.native import NativeStep
from model.interface import StateSpec, flatten_state, unflatten_state
from train.internals import has_layers, layer_shape
from train.scoring import FrameErrors, rollout

log = logging.getLogger(__name__)

# A traced step must reproduce the eager one to this (max abs difference over outputs and state) on a few
# random steps, or the eager step is used.
TRACE_TOLERANCE = 1e-5
# The C step computes the same function with its own rounding (its exp to 1e-7, other summation orders); a
# trained model's recurrence amplifies that over the checked steps (up to 1.0e-5 on the 5 steps for one
# checkpoint here), while a wrong kernel is off by 1e-2 and more.
NATIVE_TOLERANCE = 1e-4
TRACE_CHECK_STEPS = 5


def _check_inputs(image_shape: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames (binary, 30% lit) and commands a compiled step is checked on against eager."""
    gen = torch.Generator().manual_seed(0)
    frames = (torch.rand(TRACE_CHECK_STEPS + 1, 1, 1, *image_shape, generator=gen) > 0.7).float()
    return frames, torch.randn(TRACE_CHECK_STEPS + 1, 1, 2, generator=gen) * 5


class _StepModule(torch.nn.Module):
    """`model.step` over flat tensors (frame, action, *state leaves) -> (prediction, [attention (L, N)],
    *leaves), the form `torch.jit.trace` takes. The state's structure is fixed at construction."""

    def __init__(self, model: torch.nn.Module, spec: StateSpec | None, attention_layers: int) -> None:
        super().__init__()
        self.model = model
        self.spec = spec
        self.attention_layers = attention_layers

    def forward(self, frame: torch.Tensor, action: torch.Tensor, *leaves: torch.Tensor):
        state = unflatten_state(list(leaves), self.spec)
        prediction, state, internals = self.model.step(frame, action, state,
                                                       return_internals=self.attention_layers > 0)
        # One (L, N) tensor: a single conversion to numpy per step instead of one per layer.
        attention = (torch.cat(internals.attention, 0),) if self.attention_layers else ()
        return (prediction, *attention, *flatten_state(state)[0])


class OnlineModel:
    """One predictor stepped one frame at a time. `step(frame, command)` feeds i_k (H, W) uint8 and u_k (2,)
    rad/s, scores the previous prediction (`score`), and keeps the prediction of i_{k+1} in `prediction`."""

    def __init__(self, model: torch.nn.Module, label: str, jit: bool = True, native: bool = True) -> None:
        self.model = model.eval()
        self.label = label
        self.name = str(getattr(model, "name", label))
        self.config = model.config
        self.image_shape = tuple(model.config.image_shape)
        self._input_shape = (1, 1, *self.image_shape)
        self.score = FrameScore()
        self.latency = LatencyHistogram()
        with torch.no_grad():
            self._spec = flatten_state(model.init_state(1))[1]
        self.num_layers, self.num_units = layer_shape(model)
        self.has_representations = has_layers(model)
        self._plain = self._with_attention = self._native = None
        self.form = "eager"
        """The step in use: "native" (live/native.py's C step), "traced" (TorchScript) or "eager"."""
        if jit and any(True for _ in model.parameters()):
            if native:
                self._use_native()
            if self._plain is None:
                self._plain = self._trace(0)
                self._with_attention = self._trace(self.num_layers) if self.num_layers else self._plain
                if self._plain is not None and self._with_attention is not None:
                    self.form = "traced"
                else:
                    self._plain = self._with_attention = None
        self.reset()

    @property
    def traced(self) -> bool:
        """A compiled step is in use (native or TorchScript), not the eager one."""
        return self.form != "eager"

    # --- set-up ----------------------------------------------------------------------------------
    def _use_native(self) -> None:
        """live/native.py's C step where it exists and agrees with eager (both forms: with and without the
        attention); a log line says why not otherwise."""
        plain, why = NativeStep.create(self.model)
        with_attention = NativeStep.create(self.model, attention=True)[0] if plain is not None else None
        if plain is None or with_attention is None:
            log.info("%s: no native step (%s); tracing", self.label, why or "failed")
            return
        worst = max(self._disagreement(plain, 0, plain.unpack),
                    self._disagreement(with_attention, self.num_layers, with_attention.unpack))
        if not worst <= NATIVE_TOLERANCE:
            log.warning("%s: the native step differs from eager by %.3g; tracing", self.label, worst)
            return
        self._plain, self._with_attention, self._native, self.form = plain, with_attention, plain, "native"

    def _disagreement(self, step, attention_layers: int, unpack=list) -> float:
        """The largest |difference| between `step` and the eager step over outputs and state, on
        TRACE_CHECK_STEPS random steps from a state that has seen a frame; `unpack` turns `step`'s state into
        the model's leaves."""
        module = _StepModule(self.model, self._spec, attention_layers).eval()
        skip = 2 if attention_layers else 1  # outputs before the state
        frames, actions = _check_inputs(self.image_shape)
        with torch.no_grad():
            leaves = list(module(frames[0], actions[0], *flatten_state(self.model.init_state(1))[0])[skip:])
            eager_leaves, leaves_tried, worst = leaves, leaves, 0.0
            for t in range(1, TRACE_CHECK_STEPS + 1):
                eager_out = module(frames[t], actions[t], *eager_leaves)
                out = step(frames[t], actions[t], *leaves_tried)
                tried = [*out[:skip], *unpack(out[skip:])]
                worst = max(worst, *(float((a - b).abs().max()) for a, b in zip(eager_out, tried)))
                eager_leaves, leaves_tried = list(eager_out[skip:]), list(out[skip:])
        return worst

    def _trace(self, attention_layers: int):
        """A frozen traced step, or None (with a warning) if tracing fails or disagrees with eager."""
        module = _StepModule(self.model, self._spec, attention_layers).eval()
        skip = 2 if attention_layers else 1  # outputs before the state leaves
        frames, actions = _check_inputs(self.image_shape)
        try:
            # TorchScript is deprecated in favour of torch.compile, which needs a compiler toolchain and
            # minutes of compile time on a small CPU; tracing takes a second and still works. Tracer warnings
            # are what the comparison with eager steps checks.
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                leaves = flatten_state(self.model.init_state(1))[0]
                # Trace from a state that has seen a frame, so no all-zero shortcut is baked in.
                leaves = list(module(frames[0], actions[0], *leaves)[skip:])
                traced = torch.jit.freeze(torch.jit.trace(module, (frames[0], actions[0], *leaves),
                                                          check_trace=False))
                worst = self._disagreement(traced, attention_layers)
        except Exception as err:  # tracing is an optimisation: any failure falls back to eager
            log.warning("%s: TorchScript tracing failed (%s); stepping eagerly", self.label,
                        str(err).splitlines()[0] if str(err) else type(err).__name__)
            return None
        if not worst <= TRACE_TOLERANCE:
            log.warning("%s: traced step differs from eager by %.3g; stepping eagerly", self.label, worst)
            return None
        return traced

    def reset(self) -> None:
        """A new episode: the initial state, nothing predicted yet."""
        with torch.no_grad():
            state = self.model.init_state(1)
        self._leaves = flatten_state(state)[0]
        self.prediction_tensor: torch.Tensor | None = None  # (1, C, H, W) of the next frame
        self.prediction: np.ndarray | None = None  # (H, W) float32 view of it
        self.score = FrameScore()
        self.latency = LatencyHistogram()
        self._last_frame: np.ndarray | None = None

    # --- stepping --------------------------------------------------------------------------------
    def step(self, frame: np.ndarray, command: torch.Tensor, attention: bool = False,
             internals: bool = False) -> tuple[np.ndarray, list[np.ndarray] | None, list[np.ndarray] | None]:
        """Score the stored prediction against `frame` (H, W) uint8, feed (frame, command (1, 2) float32) and
        return the prediction of the next frame (H, W) float32, and, if asked, the attention per layer (N,)
        and the representations per layer (N, C, h, w). Call under `torch.no_grad()`. `latency` times the
        frame's way in, through the model, and the prediction's way out."""
        self.score.add(frame, self.prediction, self._last_frame)
        self._last_frame = frame
        t0 = time.perf_counter()
        # numpy's conversion and reshape cost a fraction of torch's on 96 values.
        x = torch.from_numpy(frame.astype(np.float32).reshape(self._input_shape))  # (1, 1, H, W)
        weights = reps = None
        if internals or (attention and self._with_attention is None):
            state = unflatten_state(self._model_leaves(), self._spec)
            prediction, state, inside = self.model.step(x, command, state, return_internals=True)
            self._leaves = flatten_state(state)[0]
            if inside is not None and inside.attention:
                weights = [a[0].numpy() for a in inside.attention]  # (N,) per layer
            if internals and inside is not None and inside.unit_outputs:
                reps = [u[0].numpy() for u in inside.unit_outputs]  # (N, C, h, w) per layer
        elif self._plain is None:
            state = unflatten_state(self._model_leaves(), self._spec)
            prediction, state, _ = self.model.step(x, command, state)
            self._leaves = flatten_state(state)[0]
        else:
            if attention and self.num_layers:
                out = self._with_attention(x, command, *self._leaves)
                weights = list(out[1].numpy())  # (N,) per layer, views of one (L, N) array
                self._leaves = list(out[2:])
            else:
                out = self._plain(x, command, *self._leaves)
                self._leaves = list(out[1:])
            prediction = out[0]
        self.prediction_tensor = prediction
        self.prediction = prediction.numpy().reshape(self.image_shape)  # (H, W), a view
        self.latency.add(time.perf_counter() - t0)
        return self.prediction, weights, reps

    def _model_leaves(self) -> list[torch.Tensor]:
        """The state as the model's leaves (the native step keeps it as one flat tensor)."""
        return self._native.unpack(self._leaves) if self._native is not None else self._leaves

    def rollout(self, commands: list[torch.Tensor], feed: str = "binary") -> np.ndarray:
        """Open loop from the current state: feed the stored prediction back as the frame with each of
        `commands` (1, 2) in turn; returns the prediction after the last one (the stored one if there are
        none). The state and the stored prediction are left as they were."""
        prediction = self.prediction_tensor
        if prediction is None:
            raise RuntimeError("OnlineModel.rollout: no frame has been fed yet")
        for prediction in rollout(self._step_leaves, prediction, self._leaves, commands, feed):
            pass
        return prediction.numpy().reshape(self.image_shape)

    def _step_leaves(self, frame: torch.Tensor, command: torch.Tensor, leaves: list) -> tuple[torch.Tensor, list]:
        """One step on the flat state (`train.scoring.rollout`'s step): traced where it could be."""
        if self._plain is not None:
            out = self._plain(frame, command, *leaves)
            return out[0], list(out[1:])
        prediction, state, _ = self.model.step(frame, command, unflatten_state(leaves, self._spec))
        return prediction, flatten_state(state)[0]


class FrameScore:
    """Predictions scored as their frames arrive (`train.scoring.FrameErrors`, as `linetracer-eval` scores):
    the model's, and copy-last-frame's (the previous frame as the guess) on the same frames.

    `add` only copies into a block of `BLOCK` rows; each full block is scored in one vectorised pass (a
    dozen numpy calls per step would cost more than the copies)."""

    BLOCK = 256

    def __init__(self) -> None:
        self.model = FrameErrors()
        self.copy_last = FrameErrors()
        self._n = 0
        self._predictions = self._targets = self._previous = None

    def add(self, frame: np.ndarray, prediction: np.ndarray | None, previous: np.ndarray | None) -> None:
        """Score `prediction` (H, W) of `frame` (H, W) {0, 1}, and `previous` (H, W) as copy-last's guess;
        nothing before the first prediction."""
        if prediction is None or previous is None:
            return
        if self._predictions is None:
            shape = (self.BLOCK, *frame.shape)
            self._predictions = np.empty(shape, np.float32)
            self._targets, self._previous = np.empty(shape, np.uint8), np.empty(shape, np.uint8)
        n = self._n
        self._predictions[n] = prediction
        self._targets[n] = frame
        self._previous[n] = previous
        self._n = n + 1
        if self._n == self.BLOCK:
            self._score_block()

    def _score_block(self) -> None:
        n = self._n
        if not n:
            return
        targets = self._targets[:n]  # (n, H, W)
        self.model.add(self._predictions[:n], targets)
        self.copy_last.add(self._previous[:n], targets)
        self._n = 0

    def metrics(self) -> dict:
        self._score_block()
        soft, binary = self.model.mse()
        return {"scored_frames": self.model.frames, "mse_soft": soft, "mse_binary": binary,
                "copy_last_mse": self.copy_last.mse()[0]}


class LatencyHistogram:
    """Latencies in log-spaced bins (1% wide, 1 us to 10 s): median and p99 to 1% in constant memory."""

    LOW_S = 1e-6
    BINS_PER_E = 100  # bins per factor e: exp(1/100) - 1 = 1% wide

    def __init__(self) -> None:
        self.counts = np.zeros(int(math.log(1e7) * self.BINS_PER_E) + 2, dtype=np.int64)
        self.count = 0
        self.total_s = 0.0
        self.max_s = 0.0

    def add(self, seconds: float) -> None:
        if seconds > self.LOW_S:
            i = min(int(math.log(seconds / self.LOW_S) * self.BINS_PER_E) + 1, len(self.counts) - 1)
        else:
            i = 0
        self.counts[i] += 1
        self.count += 1
        self.total_s += seconds
        if seconds > self.max_s:
            self.max_s = seconds

    def quantile(self, q: float) -> float:
        """Seconds at quantile q (the geometric centre of the bin holding it); nan when empty."""
        if not self.count:
            return math.nan
        i = int(np.searchsorted(np.cumsum(self.counts), q * self.count, side="left"))
        if i == 0:
            return self.LOW_S
        return self.LOW_S * math.exp((i - 0.5) / self.BINS_PER_E)

    def metrics_ms(self) -> dict:
        if not self.count:
            return {"count": 0, "median_ms": math.nan, "p99_ms": math.nan, "mean_ms": math.nan, "max_ms": math.nan}
        return {"count": self.count, "median_ms": self.quantile(0.5) * 1e3, "p99_ms": self.quantile(0.99) * 1e3,
                "mean_ms": self.total_s / self.count * 1e3, "max_ms": self.max_s * 1e3}
