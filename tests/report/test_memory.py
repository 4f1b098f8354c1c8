"""The twin-drive memory measure (report/memory.py): zero for a model that keeps nothing, above zero for one
that keeps the cue, intervals over episodes, and the layer swap."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from model import PRESETS, build_model
from report.memory import Event, TwinEpisodes, episodes_for_power, layer_shares, memory_gains, summarize

H, W, T = 8, 12, 14
CUE, PROBE = 2, 9  # frames where the cue and the probe first appear


def twin_episodes(sides: list[int], delay: int = 7) -> TwinEpisodes:
    """Blank drives but for a cue pixel in row 5 from frame CUE to CUE + 2 (column 0 on side +1, 11 on -1) and
    a probe pixel in row 0 from frame PROBE on, on the cue's side; the twins the other way round."""
    def drive(side):
        frames, marks = np.zeros((T, H, W), np.uint8), np.full((T, H, W), -1, np.int16)
        col = 0 if side > 0 else W - 1
        frames[CUE:CUE + 3, 5, col], marks[CUE:CUE + 3, 5, col] = 1, 0
        frames[PROBE:, 0, col], marks[PROBE:, 0, col] = 1, 1
        return frames, marks

    own = [drive(s) for s in sides]
    other = [drive(-s) for s in sides]
    events = [Event(episode=e, onset=PROBE, mark=1, delay_steps=delay, cue_onset=CUE) for e in range(len(sides))]
    return TwinEpisodes(frames=np.stack([f for f, _ in own]), twin_frames=np.stack([f for f, _ in other]),
                        actions=np.zeros((len(sides), T, 2), np.float32), marks=np.stack([m for _, m in own]),
                        twin_marks=np.stack([m for _, m in other]), events=events)


class Remembers(torch.nn.Module):
    """Predicts the last frame, plus row 0 lit on whichever edge column has ever been lit before it: handed
    the cue, it knows where the probe will appear."""

    def forward(self, frames, actions, state=None):
        last = torch.cat([torch.zeros_like(frames[:, :1]), frames[:, :-1]], 1)  # (B, T, 1, H, W)
        seen = torch.cummax(last[..., 5:6, :], 1).values  # (B, T, 1, 1, W) every earlier frame's row 5
        predictions = last.clone()
        predictions[..., 0:1, :] = torch.maximum(predictions[..., 0:1, :], seen)
        return SimpleNamespace(predictions=predictions)


def test_a_model_that_keeps_nothing_scores_exactly_zero():
    twins = twin_episodes([1, -1, 1])
    gains = memory_gains(build_model("copy_last", PRESETS["table1"]), twins)
    assert np.array_equal(gains, np.zeros(3))


def test_a_model_handed_the_cue_scores_above_zero():
    twins = twin_episodes([1, -1, 1, -1])
    gains = memory_gains(Remembers(), twins)
    # From its own history it predicts the probe's pixel; from the twin's, the other edge's: a squared error of
    # 1 on each of the two probe pixels.
    assert gains == pytest.approx(np.full(4, 1.0))
    (summary,) = summarize(gains, twins.events)
    assert summary.episodes == 4 and summary.mean == pytest.approx(1.0) and summary.excludes_zero


def test_the_interval_is_over_episodes_not_events():
    events = [Event(0, 5, 1, 10, 1), Event(0, 9, 1, 10, 1), Event(1, 5, 1, 10, 1), Event(2, 5, 1, 10, 1)]
    gains = np.array([1.0, 3.0, 2.0, 4.0])
    (summary,) = summarize(gains, events)
    assert summary.events == 4 and summary.episodes == 3
    means = np.array([2.0, 2.0, 4.0])
    half = 4.303 * means.std(ddof=1) / math.sqrt(3)  # t(2) 95%
    assert summary.mean == pytest.approx(means.mean())
    assert (summary.low, summary.high) == pytest.approx((means.mean() - half, means.mean() + half))


def test_power_needs_more_episodes_for_a_smaller_effect():
    assert episodes_for_power(0.1, 0.2) > episodes_for_power(0.2, 0.2) > 0
    assert episodes_for_power(0.0, 0.2) == 0


def test_layer_shares_of_an_untrained_network_are_finite_per_delay_and_layer():
    torch.manual_seed(0)
    model = build_model("mtafa", PRESETS["slow"])
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    shares = layer_shares(model, twin_episodes([1, -1]))
    assert list(shares) == [7] and len(shares[7]) == 3
    assert all(math.isfinite(v) for v in shares[7])
