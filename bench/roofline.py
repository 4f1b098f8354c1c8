"""`linetracer-bench train --roofline`: how much of the CPU's arithmetic training uses, per model.

For every model: its FLOPs per frame (forward and backward, counted by `torch.utils.flop_counter` on the
model's reference computation: for MT-AFA-PredNet `forward_stepwise`, the equations step after step, so that
the count is the model's arithmetic whatever the fast path does), the training step's frames/s as the trainer
runs it (a batch of chunks with the state carried from the last, forward, backward, gradient clipping, Adam)
at one thread and at the trainer's automatic thread count, and the fraction of a reference that reaches near
the core's peak: a dense 3x3 convolution, 64 -> 64 channels on 16x16 maps at batch 64, forward and backward.
Model blocks and reference blocks alternate, so a shared machine slows both alike; each figure is the best of
its blocks (other processes only ever add time).
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from bench.model import synthetic_sequences
from model import PRESETS, build_model, carry_state
from model.native import load_library, native_training
from model.interface import detached
from train.config import TrainConfig
from train.allocator import keep_freed_memory
from train.threads import resolve_threads
from train.trainer import adam

ROOFLINE_MODELS = ("mtafa", "mtafa_fused", "mtafa_stepwise", "mtafa_noaction", "prednet", "convlstm_action",
                   "lstm_action", "lstm")
"""mtafa: MT-AFA-PredNet as the trainer runs it (model/native.c where it compiled); mtafa_fused: its torch form
(model/fused.py), what runs without a C compiler; mtafa_stepwise: `forward_stepwise` (autograd over every
step), the form before model/fused.py."""
_FORMS = {"mtafa_stepwise": "mtafa", "mtafa_fused": "mtafa"}
GOAL_FRACTION = 0.45


def _reference_flops_per_s(blocks: int) -> float:
    """FLOP/s of a dense 3x3 convolution (64 -> 64, 16x16, batch 64) forward and backward, best of `blocks`."""
    x = torch.randn(64, 64, 16, 16, requires_grad=True)
    w = torch.randn(64, 64, 3, 3, requires_grad=True)
    flops = 3 * 2 * 64 * 64 * 9 * 16 * 16 * 64  # forward, and the input and weight gradients
    best = 0.0
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(4):
            F.conv2d(x, w, padding=1).sum().backward()
        best = max(best, 4 * flops / (time.perf_counter() - start))
    return best


def _without_native(model: torch.nn.Module):
    def forward(*args):
        with native_training(False):
            return model(*args)
    return forward


@dataclass
class _Trainee:
    """One model trained as the trainer does, on synthetic line sequences of the camera's shape."""

    name: str
    batch: int
    window: int

    def __post_init__(self) -> None:
        torch.manual_seed(0)
        self.model = build_model(_FORMS.get(self.name, self.name), PRESETS["table1"])
        self.forward = self.model.forward_stepwise if self.name == "mtafa_stepwise" else self.model
        if self.name == "mtafa_fused":
            self.forward = _without_native(self.model)
        self.params = [p for p in self.model.parameters() if p.requires_grad]
        self.optimizer = adam(self.params, 1e-3)
        # Several chunks' worth of frames, walked in order with the state carried, as --sampling streams does.
        self.frames, self.actions = synthetic_sequences(self.batch, 8 * (self.window - 1) + 1, seed=2)
        self.fresh = self.model.init_state(self.batch)
        self.state = self.fresh
        self.chunk = 0

    def flops_per_frame(self) -> float:
        """The model's arithmetic: its reference form's (`forward_stepwise` where there is one; the fast
        path's unrolled small convolutions do more multiplications than the convolutions they stand for)."""
        frames, actions = self.frames[:, :self.window], self.actions[:, :self.window]
        reference = getattr(self.model, "forward_stepwise", self.model)
        with FlopCounterMode(display=False) as counter:
            reference(frames, actions).loss.backward()
        self.optimizer.zero_grad(set_to_none=True)
        return counter.get_total_flops() / (self.batch * self.window)

    def step(self) -> None:
        start = self.chunk * (self.window - 1)
        frames = self.frames[:, start:start + self.window]
        actions = self.actions[:, start:start + self.window]
        restart = torch.full((self.batch,), self.chunk == 0)
        out = self.forward(frames, actions, carry_state(self.state, self.fresh, restart))
        self.state = detached(out.state)
        self.optimizer.zero_grad(set_to_none=True)
        out.loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, 1.0)
        self.optimizer.step()
        self.chunk = (self.chunk + 1) % 8

    def frames_per_s(self, seconds: float) -> float:
        """The training rate over one block of about `seconds`."""
        self.step()
        start, steps = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            self.step()
            steps += 1
        return steps * self.batch * self.window / (time.perf_counter() - start)


def roofline(models: list[str], batch: int, window: int, blocks: int, seconds: float) -> list[dict]:
    """One row per model and thread count: FLOPs per frame, frames/s, GFLOP/s, reference GFLOP/s, fraction."""
    keep_freed_memory()  # as the trainer does
    rows = []
    thread_counts = sorted({1, resolve_threads(0)})
    for name in models:
        trainee = _Trainee(name, batch, window)
        flops = trainee.flops_per_frame() if trainee.params else 0.0
        for threads in thread_counts:
            torch.set_num_threads(threads)
            rates, references = [], []
            for _ in range(blocks):  # interleaved: model, reference, model, ...
                rates.append(trainee.frames_per_s(seconds) if trainee.params else 0.0)
                references.append(_reference_flops_per_s(1))
            rate, reference = max(rates), max(references)
            rows.append({"model": name, "threads": threads, "parameters": sum(p.numel() for p in trainee.params),
                         "mflop_per_frame": flops / 1e6, "frames_per_s": rate, "gflop_per_s": rate * flops / 1e9,
                         "reference_gflop_per_s": reference / 1e9, "fraction": rate * flops / reference})
    return rows


def print_roofline(rows: list[dict], batch: int, window: int) -> None:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            cpu = next(line.split(":", 1)[1].strip() for line in info if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"training at batch {batch} x window {window} (the trainer's defaults unless given), torch "
          f"{torch.__version__}, {cpu}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}\n")
    print("| model | threads | parameters | MFLOP / frame | frames/s | GFLOP/s | reference GFLOP/s | fraction |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['model']} | {r['threads']} | {r['parameters']:,} | {r['mflop_per_frame']:.2f} | "
              f"{r['frames_per_s']:,.0f} | {r['gflop_per_s']:.1f} | {r['reference_gflop_per_s']:.1f} | "
              f"{r['fraction']:.2f} |")
    by_name = {(r["model"], r["threads"]): r for r in rows}
    mtafa = by_name.get(("mtafa", 1))
    if mtafa:
        form = "model/native.c" if load_library()[0] is not None else "model/fused.py: no C compiler"
        verdict = "met" if mtafa["fraction"] >= GOAL_FRACTION else "missed"
        others = [f"{mtafa['frames_per_s'] / by_name[name, 1]['frames_per_s']:.2f}x {label}'s frames/s"
                  for name, label in (("mtafa_fused", "the torch form"), ("mtafa_stepwise", "the stepwise form"))
                  if (name, 1) in by_name]
        print(f"\nmtafa ({form}) at one thread: {mtafa['fraction']:.2f} of the reference (goal >= "
              f"{GOAL_FRACTION}: {verdict})" + "".join(f", {o}" for o in others))


def main_roofline(models: list[str], batch: int | None, window: int | None, blocks: int, seconds: float) -> int:
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    batch = defaults["batch"] if batch is None else batch
    window = defaults["window"] if window is None else window
    rows = roofline(models, batch, window, blocks, seconds)
    print_roofline(rows, batch, window)
    return 0
