"""The numbers behind claims 2-5: what the trained model's generative units do along recorded drives.

The model is a pure predictor (it never steers), so running it over a recorded episode step by step is
what it would compute online on the same drive. `trace` keeps, for every step k, the internals of
`model.step(i_k, a_k)` (the state at k + 1, see model/interface.py StepInternals), in the one shape of
model internals, `train.internals.SequenceInternals`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from collect import keys
from model import states_along
from train.internals import SequenceInternals, step_internals_batch
from train.trainer import frames_to_tensor

# Turning classes of claim 5, from the wheel command: (right - left) / mean speed.
TURN_CLASSES = ("left", "straight", "right")
TURN_THRESHOLD = 0.15
"""|omega_r - omega_l| / mean(omega) above this is a turn; the line follower's straights stay below it."""


def trace(model: torch.nn.Module, episode: dict[str, np.ndarray], steps: int | None = None) -> SequenceInternals:
    return trace_batch(model, [episode], steps)[0]


def trace_batch(model: torch.nn.Module, episodes: list[dict[str, np.ndarray]],
                steps: int | None = None) -> list[SequenceInternals]:
    """`trace` of several episodes stepped as one batch (each from the zero state; a shorter episode is
    padded with its last frame and cut back to its own length: the model is causal)."""
    lengths = [len(ep[keys.IMAGE]) if steps is None else min(steps, len(ep[keys.IMAGE])) for ep in episodes]
    frames, actions = batch_inputs(episodes, max(lengths))
    return [stepped.cut(n) for stepped, n in zip(step_internals_batch(model, frames, actions), lengths)]


def batch_inputs(episodes: list[dict[str, np.ndarray]], length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The episodes' frames (B, length, 1, H, W) and actions (B, length, A) as one batch, each cut or padded
    with `pad_rows`."""
    frames = frames_to_tensor(np.stack([pad_rows(ep[keys.IMAGE], length) for ep in episodes]))  # (B, T, 1, H, W)
    actions = np.stack([pad_rows(ep[keys.ACTION], length) for ep in episodes]).astype(np.float32)  # (B, T, A)
    return frames, torch.from_numpy(actions)


@torch.no_grad()
def states_at(model: torch.nn.Module, episodes: list[dict[str, np.ndarray]], wanted: list[list[int]],
              read: Callable[[Any, int], Any]) -> list[list[Any]]:
    """Run `model` over the episodes as one batch, each from the zero state; for episode b, `read(state, b)`
    of the state after frame k (the one `model.step` on frame k returns), for every k in wanted[b] (in that
    order): S(k + 1) of `model.states_along`, whose one pass needs frame k + 1 in the batch; after the longest k
    it is padding that only a discarded prediction reads."""
    length = max(max(ks) for ks in wanted) + 1
    frames, actions = batch_inputs(episodes, length + 1)
    at_step: dict[int, list[int]] = {}
    for b, ks in enumerate(wanted):
        for k in ks:
            at_step.setdefault(k, []).append(b)
    after = sorted(at_step)
    # the state after frame k is S(k + 1)
    _, read_at = states_along(model, frames, actions, [k + 1 for k in after],
                              lambda step, state: {b: read(state, b) for b in at_step[step - 1]})
    by_k = dict(zip(after, read_at))
    return [[by_k[k][b] for k in ks] for b, ks in enumerate(wanted)]


def pad_rows(array: np.ndarray, length: int) -> np.ndarray:
    """(T, ...) -> (length, ...): cut, or the last row repeated (steps past T are never read back)."""
    if len(array) >= length:
        return array[:length]
    return np.concatenate([array, np.repeat(array[-1:], length - len(array), 0)])


def relative_change(series: np.ndarray) -> float:
    """Mean over t of |x(t) - x(t-1)|_1 / mean_t |x(t)|_1 for (T, ...): how fast a layer's state moves,
    in units of its own size, so layers of different scale compare."""
    flat = series.reshape(len(series), -1)  # (T, D)
    size = np.abs(flat).sum(1).mean()
    if len(flat) < 2 or size == 0:
        return float("nan")
    return float(np.abs(np.diff(flat, axis=0)).sum(1).mean() / size)


def layer_changes(tr: SequenceInternals) -> list[float]:
    """Claim 2: the relative step-to-step change of each layer's R_l, bottom first."""
    return [relative_change(m) for m in tr.mixed]


def turn_classes(actions: np.ndarray) -> np.ndarray:
    """(T, 2) wheel commands -> (T,) index into TURN_CLASSES."""
    left, right = actions[:, 0].astype(np.float64), actions[:, 1].astype(np.float64)
    mean = np.maximum((np.abs(left) + np.abs(right)) / 2, 1e-6)
    turn = (right - left) / mean
    return np.where(turn > TURN_THRESHOLD, 0, np.where(turn < -TURN_THRESHOLD, 2, 1))


def attention_by_class(attention: np.ndarray, classes: np.ndarray, names: tuple[str, ...]) -> dict:
    """Claim 5: (T, L, N) weights and (T,) class indices -> {class: (L, N) mean weights, count}."""
    out = {}
    for c, name in enumerate(names):
        mask = classes == c
        if mask.any():
            out[name] = {"mean": attention[mask].mean(0).tolist(), "count": int(mask.sum())}
    return out


def specialisation(by_class: dict, a: str = "left", b: str = "right") -> list[dict]:
    """Claim 5, per layer: the largest gap |mean w_d(a) - mean w_d(b)| over units d, and whether the
    dominant unit differs between the two classes."""
    if a not in by_class or b not in by_class:
        return []
    wa, wb = np.asarray(by_class[a]["mean"]), np.asarray(by_class[b]["mean"])  # (L, N)
    return [{"layer": l + 1, "max_gap": float(np.abs(wa[l] - wb[l]).max()),
             "dominant": [int(wa[l].argmax()) + 1, int(wb[l].argmax()) + 1],
             "switches": bool(wa[l].argmax() != wb[l].argmax())} for l in range(len(wa))]


def linear_probe(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, test_y: np.ndarray,
                 classes: int, seed: int = 0, epochs: int = 300, weight_decay: float = 1e-3) -> float:
    """Claim 4: multinomial logistic regression (standardised features, full-batch Adam) trained on one
    set of episodes; the accuracy on another."""
    probabilities = probe_probabilities(train_x, train_y, test_x, classes, seed, epochs, weight_decay)
    return float((probabilities.argmax(1) == test_y).mean())


def probe_probabilities(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, classes: int, seed: int = 0,
                        epochs: int = 300, weight_decay: float = 1e-3) -> np.ndarray:
    """`linear_probe`'s model, trained on (train_x, train_y): its class probabilities (M, classes) on test_x."""
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    gen = torch.Generator().manual_seed(seed)
    x = torch.from_numpy(((train_x - mean) / std).astype(np.float32))  # (M, D)
    y = torch.from_numpy(train_y.astype(np.int64))
    layer = torch.nn.Linear(x.shape[1], classes)
    with torch.no_grad():
        layer.weight.copy_(0.01 * torch.randn(layer.weight.shape, generator=gen))
        layer.bias.zero_()
    optimizer = torch.optim.Adam(layer.parameters(), lr=0.05, weight_decay=weight_decay)
    for _ in range(epochs):
        loss = torch.nn.functional.cross_entropy(layer(x), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        test = torch.from_numpy(((test_x - mean) / std).astype(np.float32))
        return torch.softmax(layer(test), 1).numpy()  # (M_test, classes)
