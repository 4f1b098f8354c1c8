"""How much of a cue does a model keep: the twin-drive memory measure of the cue-delay task (issue 19).

A cue-delay drive (robot/cue.py) and its twin have the same poses and actions; their frames differ only at
the marks, whose sides are flipped in the twin. At the frame where a probe first appears (its *onset*), a
model that remembers its pair's cue predicts the probe's pixels better from the drive's own history than
from the twin's (the same actions, the opposite cue). The measure, per onset event:

    gain = err(twin history) - err(own history),   err = mean over the probe's pixels of (prediction - frame)^2

averaged over both directions (the twin is a drive too). The probe's pixels are those where the probe lies
in either drive's frame at its onset. A model that keeps nothing of the past beyond what both drives'
frames share scores exactly 0 (copy-last-frame does: at the onset both drives' last frames are blank where
the probe appears), whatever its architecture; the measure needs nothing of the model but its predictions.

`layer_shares` says which layer holds what is kept: at mid-gap, between the cue's onset and the probe's,
only layer l's state (R^d_l, cells, R_l) is swapped for the twin's, the drive goes on from there, and the
share of the gain that swap takes away is layer l's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from model import batch_dims, concat_states, states_along


@dataclass(frozen=True)
class Event:
    """One probe's first appearance."""

    episode: int
    onset: int
    """The frame the probe first appears in (in both drives: the same pose)."""
    mark: int
    """The probe's mark id (its pixels in the mark images)."""
    delay_steps: int
    """Its pair's nominal delay D."""
    cue_onset: int
    """The frame its cue first appeared in (-1 if never seen)."""


@dataclass
class TwinEpisodes:
    """Drives and their twins, (E, T, ...) arrays, and the probe onsets to score."""

    frames: np.ndarray  # (E, T, H, W) uint8 {0, 1}
    twin_frames: np.ndarray  # (E, T, H, W)
    actions: np.ndarray  # (E, T, A) rad/s
    marks: np.ndarray  # (E, T, H, W) int16: the mark each pixel of the drive's frame sees, -1 none
    twin_marks: np.ndarray  # (E, T, H, W) the same for the twin
    events: list[Event]

    def __post_init__(self) -> None:
        shape = self.frames.shape
        for name in ("twin_frames", "marks", "twin_marks"):
            if getattr(self, name).shape != shape:
                raise ValueError(f"TwinEpisodes.{name} has shape {getattr(self, name).shape}, frames {shape}")
        if self.actions.shape[:2] != shape[:2]:
            raise ValueError(f"TwinEpisodes.actions has shape {self.actions.shape}, frames {shape}")
        for event in self.events:
            if not (0 <= event.episode < shape[0] and 1 <= event.onset < shape[1]):
                raise ValueError(f"TwinEpisodes: {event} lies outside {shape[0]} episodes of {shape[1]} frames")


def _frames(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).unsqueeze(2)  # (E, T, 1, H, W)


@torch.no_grad()
def predictions(model: torch.nn.Module, frames: np.ndarray, actions: np.ndarray, batch: int = 16) -> np.ndarray:
    """(E, T, H, W) float32: each frame's prediction from the episode's own history, from the zero state."""
    model.eval()
    out = []
    for start in range(0, len(frames), batch):
        result = model(_frames(frames[start:start + batch]), torch.from_numpy(
            np.ascontiguousarray(actions[start:start + batch], dtype=np.float32)))
        out.append(result.predictions[:, :, 0].numpy())
    return np.concatenate(out)


def _probe_pixels(twins: TwinEpisodes, event: Event) -> np.ndarray:
    """(H, W) bool: where the probe lies in either drive's frame at its onset."""
    e, k = event.episode, event.onset
    return (twins.marks[e, k] == event.mark) | (twins.twin_marks[e, k] == event.mark)


def event_gains(own: np.ndarray, twin: np.ndarray, twins: TwinEpisodes) -> np.ndarray:
    """(n events,) the symmetric gain of each event from the predictions over the drives (`own`) and over
    their twins (`twin`), both (E, T, H, W)."""
    gains = np.empty(len(twins.events))
    for i, event in enumerate(twins.events):
        e, k = event.episode, event.onset
        pixels = _probe_pixels(twins, event)
        if not pixels.any():
            gains[i] = math.nan
            continue

        def err(prediction, frame):
            return float(np.mean((prediction[pixels] - frame[pixels]) ** 2))

        drive, other = twins.frames[e, k].astype(np.float32), twins.twin_frames[e, k].astype(np.float32)
        gains[i] = 0.5 * ((err(twin[e, k], drive) - err(own[e, k], drive)) + (err(own[e, k], other) - err(twin[e, k], other)))
    return gains


def twin_predictions(model: torch.nn.Module, twins: TwinEpisodes) -> tuple[np.ndarray, np.ndarray]:
    """`predictions` over the drives and over their twins, (E, T, H, W) each: all 2E rows in one batch, since a
    step costs far less per row at 2E rows than at a few (the time goes into many small operations)."""
    both = predictions(model, np.concatenate([twins.frames, twins.twin_frames]),
                       np.concatenate([twins.actions, twins.actions]), batch=2 * len(twins.frames))
    e = len(twins.frames)
    return both[:e], both[e:]


def memory_gains(model: torch.nn.Module, twins: TwinEpisodes) -> np.ndarray:
    """(n events,) the gain of every onset event for `model`."""
    return event_gains(*twin_predictions(model, twins), twins)


# Two-sided 95% Student t quantiles by degrees of freedom (1..30); above, the normal's 1.96 is within 2%.
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t95(dof: int) -> float:
    return _T95[dof - 1] if 1 <= dof <= len(_T95) else 1.96


@dataclass(frozen=True)
class DelaySummary:
    """The gain at one delay, with its interval over episodes (each episode's events averaged first: the
    events of one drive share its state, so they are not independent)."""

    delay_steps: int
    events: int
    episodes: int
    mean: float
    sd: float
    """The standard deviation of the episodes' mean gains."""
    low: float
    high: float
    """The 95% t-interval of the mean over episodes."""

    @property
    def excludes_zero(self) -> bool:
        return self.low > 0


def summarize(gains: np.ndarray, events: list[Event]) -> list[DelaySummary]:
    """One `DelaySummary` per nominal delay, shortest first."""
    out = []
    for delay in sorted({e.delay_steps for e in events}):
        per_episode: dict[int, list[float]] = {}
        for gain, event in zip(gains, events):
            if event.delay_steps == delay and math.isfinite(gain):
                per_episode.setdefault(event.episode, []).append(float(gain))
        means = np.array([np.mean(v) for v in per_episode.values()])
        n = len(means)
        count = sum(len(v) for v in per_episode.values())
        if n == 0:
            out.append(DelaySummary(delay, 0, 0, math.nan, math.nan, math.nan, math.nan))
            continue
        mean = float(means.mean())
        sd = float(means.std(ddof=1)) if n > 1 else math.nan
        half = t95(n - 1) * sd / math.sqrt(n) if n > 1 else math.nan
        out.append(DelaySummary(delay, count, n, mean, sd, mean - half, mean + half))
    return out


def episodes_for_power(effect: float, sd: float, dof_guess: int = 40) -> int:
    """Episodes needed for a 95% interval of half-width effect / 2 (a gain of `effect` then excludes 0 with
    room), given the episode-level standard deviation `sd`: n >= (2 t sd / effect)^2."""
    if not (effect > 0 and sd > 0):
        return 0
    return math.ceil((2 * t95(dof_guess) * sd / effect) ** 2)


def _select(state, rows: torch.Tensor):
    """The batch rows `rows` of a state (tensors in NamedTuples and tuples, batch first)."""
    if isinstance(state, torch.Tensor):
        return state[rows]
    values = [_select(s, rows) for s in state]
    return type(state)(*values) if hasattr(state, "_fields") else type(state)(values)


def _swap_layer(state, twin_state, layer: int | None):
    """`state` with layer `layer`'s units, cells and mixed representation from `twin_state` (PredNetState);
    layer None: the whole state the twin's."""
    if layer is None:
        return twin_state

    def swapped(own, twin):
        values = list(own)
        values[layer] = twin[layer]
        return tuple(values)

    return state._replace(unit_outputs=swapped(state.unit_outputs, twin_state.unit_outputs),
                          cells=swapped(state.cells, twin_state.cells),
                          mixed=swapped(state.mixed, twin_state.mixed))


@torch.no_grad()
def gains_and_shares(model: torch.nn.Module, twins: TwinEpisodes) -> tuple[np.ndarray, dict[int, list[float]]]:
    """`memory_gains` and `layer_shares` from one pass over the drives and their twins (the pass that predicts
    every frame also keeps the states at mid-gap)."""
    model.eval()
    layers = model.config.num_layers
    events = [e for e in twins.events if 0 <= e.cue_onset < e.onset - 1]
    frames, twin_frames = _frames(twins.frames), _frames(twins.twin_frames)
    actions = torch.from_numpy(np.ascontiguousarray(twins.actions, dtype=np.float32))
    mids = [(e.cue_onset + e.onset) // 2 for e in events]  # >= 1: an event's probe comes 2 frames after its cue
    # The drives' and the twins' predictions, and their states at every mid-gap, in one pass (rows E.. are the
    # twins): S(mid) of a drive's event is row `episode`, of its twin row `episode + E`.
    e = len(twins.frames)
    rows_at: dict[int, list[int]] = {}
    for event, mid in zip(events, mids):
        rows_at.setdefault(mid, []).append(event.episode)
    steps = sorted(rows_at)

    def keep(step: int, state) -> dict:  # only the rows of the events halfway at `step`, own and twin
        return {r: _select(state, torch.tensor([r])) for row in rows_at[step] for r in (row, row + e)}

    passed, kept = states_along(model, torch.cat([frames, twin_frames]), torch.cat([actions, actions]), steps, keep)
    states = {(r, step): state for step, rows in zip(steps, kept) for r, state in rows.items()}
    both = passed[:, :, 0].numpy()
    gains = event_gains(both[:e], both[e:], twins)
    dims = batch_dims(model)
    if not events:
        return gains, {}
    # Continue every event from its mid-gap with the drive's own frames: the events of one delay and all 2 + L
    # states (own, the twin's, layer l's swapped) in one batch, each row read at its own probe onset.
    numerators: dict[int, np.ndarray] = {}
    denominators: dict[int, float] = {}
    by_delay: dict[int, list[int]] = {}
    for i, event in enumerate(events):
        by_delay.setdefault(event.delay_steps, []).append(i)
    last = frames.shape[1] - 1
    for delay, members in by_delay.items():
        rows = [events[i].episode for i in members]
        starts = [mids[i] for i in members]
        lengths = torch.tensor([events[i].onset - mids[i] for i in members])
        span = int(lengths.max())
        # frames past a row's onset only feed predictions after it (never read); past the end, the last frame
        index = torch.stack([torch.arange(s, s + span + 1).clamp_max(last) for s in starts])  # (n, span + 1)
        row_index = torch.tensor(rows)[:, None]
        source, moves = frames[row_index, index], actions[row_index, index]  # (n, span + 1, ...)
        own = concat_states([states[(r, s)] for r, s in zip(rows, starts)], dims)
        twin = concat_states([states[(r + e, s)] for r, s in zip(rows, starts)], dims)
        variants = [own, _swap_layer(own, twin, None)] + [_swap_layer(own, twin, l) for l in range(layers)]
        n, v = len(members), len(variants)
        predicted = model(source.repeat(v, 1, 1, 1, 1), moves.repeat(v, 1, 1), concat_states(variants, dims)).predictions[:, :, 0]
        at_onset = predicted[torch.arange(n * v), lengths.repeat(v)].reshape(v, n, *predicted.shape[2:])
        truth = frames[torch.tensor(rows), torch.tensor([events[i].onset for i in members]), 0]  # (n, H, W)
        pixels = torch.from_numpy(np.stack([_probe_pixels(twins, events[i]) for i in members]))  # (n, H, W)
        errors = (((at_onset - truth) ** 2 * pixels).sum((2, 3)) / pixels.sum((1, 2)).clamp_min(1)).numpy()  # (v, n)
        whole = errors[1] - errors[0]
        per_layer = (errors[2:] - errors[0]).T  # (n, L)
        numerators[delay] = per_layer.sum(0)
        denominators[delay] = float(whole.sum())
    shares = {d: (numerators[d] / denominators[d]).tolist() if denominators[d] > 0 else [math.nan] * layers
              for d in sorted(numerators)}
    return gains, shares


def layer_shares(model: torch.nn.Module, twins: TwinEpisodes) -> dict[int, list[float]]:
    """Per delay, each layer's share of what the twin's state at mid-gap costs: sum over events of
    (err with layer l's state swapped for the twin's - err own) / sum of (err with the whole state swapped -
    err own), the drive going on with its own frames from mid-gap (halfway between the cue's onset and the
    probe's) to the probe's onset; errors on the probe's pixels against the drive's frame. Events whose cue
    was never seen are skipped. Needs a model whose state has layers (MT-AFA-PredNet's `PredNetState`)."""
    return gains_and_shares(model, twins)[1]


def twin_episodes(ds, episode_ids=None, length: int | None = None) -> TwinEpisodes:
    """`TwinEpisodes` of a store with twins (collect.dataset.Dataset), from `collect.twins.twin_arrays`."""
    from collect.twins import twin_arrays

    arrays = twin_arrays(ds, episode_ids, length)
    events = [Event(e.episode, e.onset, e.mark, e.delay_steps, e.cue_onset) for e in arrays.events]
    return TwinEpisodes(arrays.frames, arrays.twin_frames, arrays.actions, arrays.marks, arrays.twin_marks, events)
