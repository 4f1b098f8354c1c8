"""Predicted frames scored, and open-loop rollouts, once each for `linetracer-eval` (train/evaluate.py) and the
closed loop with the model online (live/online.py, live/loop.py).

`FrameErrors` sums the squared error of predictions against the frames they predict, soft (the
probabilities) and binarised at 0.5. `rollout` runs a model open loop: from a state and its prediction, the
prediction is fed back as the next frame (`ROLLOUT_FEEDS`: soft, or binarised at 0.5 like the frames the
model was trained on) with each given action in turn.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import torch

ROLLOUT_FEEDS = ("soft", "binary")


class FrameErrors:
    """Squared-error sums of predicted frames: soft and binarised at 0.5, over `pixels` scored pixels."""

    def __init__(self) -> None:
        self.soft_sq = 0.0
        self.binary_sq = 0.0
        self.pixels = 0
        self.frames = 0

    def add(self, predictions: np.ndarray, frames: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Score predictions (n, H, W) probabilities or {0, 1} against frames (n, H, W) {0, 1} (float32 or
        integers), or only the rows where `mask` (n,) is true."""
        if mask is not None:
            predictions, frames = predictions[mask], frames[mask]
        predictions = np.asarray(predictions, dtype=np.float32)
        frames = np.asarray(frames, dtype=np.float32)
        # Squares in float32, summed per call into float64 running totals.
        self.soft_sq += float(((predictions - frames) ** 2).sum())
        self.binary_sq += float((((predictions > 0.5).astype(np.float32) - frames) ** 2).sum())
        self.pixels += int(frames.size)
        self.frames += len(frames)

    def mse(self) -> tuple[float, float]:
        """(soft, binary) mean squared error per pixel; NaN before anything was scored."""
        if not self.pixels:
            return math.nan, math.nan
        return self.soft_sq / self.pixels, self.binary_sq / self.pixels

    def metrics(self) -> dict:
        soft, binary = self.mse()
        return {"frames": self.frames, "mse_soft": soft, "mse_binary": binary}


Step = Callable[[torch.Tensor, torch.Tensor, object], tuple[torch.Tensor, object]]


def rollout(step: Step, prediction: torch.Tensor, state, actions: Sequence[torch.Tensor],
            feed: str = "binary") -> Iterator[torch.Tensor]:
    """Open loop from `state` and its `prediction` (B, C, H, W): for each action (B, A), the prediction is fed
    back as the frame (`feed`: soft, or binarised at 0.5) and `step(frame, action, state) -> (prediction,
    state)` runs; yields each new prediction."""
    if feed not in ROLLOUT_FEEDS:
        raise ValueError(f"rollout: feed must be one of {', '.join(ROLLOUT_FEEDS)}, got {feed!r}")
    for action in actions:
        fed = prediction if feed == "soft" else (prediction > 0.5).to(prediction.dtype)
        prediction, state = step(fed, action, state)
        yield prediction


def model_step(model: torch.nn.Module) -> Step:
    """`rollout`'s step for a model of `model/` (its `step` without internals)."""
    def step(frame: torch.Tensor, action: torch.Tensor, state):
        prediction, state, _ = model.step(frame, action, state)
        return prediction, state
    return step
