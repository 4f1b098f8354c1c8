"""Claim 7, the paper's title claim, where remembering pays: the cue-delay task (issue 19).

On a cue-delay track (robot/cue.py) a cue mark beside the line is followed, D control steps later, by a probe
mark on the same side; the side is drawn per episode, and nothing but the cue tells it. Each drive has a
twin: the same poses and actions read through the floor with every side flipped. At a probe's first frame a
model that keeps its cue predicts the probe's pixels better from its own history than from the twin's: the
*gain* (report/memory.py), zero for a model that keeps nothing. Every network below is warm-started from the
report's network of the same model and seed (its preset's, or Table 1's for the presets the report trains only
here) and trained on cue-delay drives in chunks of `CUE_WINDOW` frames, longer than the longest delay drove
(up to 1.3 D), so that the gradient reaches from every probe back to its cue.

Rules, fixed here before any number (D: the pair's nominal delay; an interval is the 95% t-interval of the
mean gain over the held-out drives, each drive's events averaged first):
- power control: at the shortest delay some network's interval lies above 0 in every seed; otherwise every
  verdict below is inconclusive (the measure could not see a memory even where the cue is still in view);
- 7a, the title claim: at every delay D >= LONG_DELAY the slow (`slow`) or the learned-tau (`learned`) network's
  gain exceeds the tau = 1 network's by MARGIN in every seed; it does not hold when the power control passed
  and, for both networks, the mean difference over seeds and long delays is <= 0; inconclusive otherwise;
- 7b, the top layer holds what is kept: swapping only the top layer's state for the twin's at mid-gap takes
  away more of the gain than swapping layer 1's, for the slow and the learned network, in every seed, at the
  delays whose gain interval excludes 0 (averaged over them); does not hold when the mean says the opposite;
  inconclusive when no delay's interval excludes 0;
- 7c, learned time constants follow the data: the learned top layer's tau is larger (by MIN_EFFECT, 1%) when the
  longest delay of the training drives is 100 steps than when it is 25, in every seed; does not hold when the mean is not larger by that 1%;
- 7e, the MTRNN form (`slow_cell`, the cell leaks too: a departure from the paper's Eq 9) by 7a's rule against
  tau = 1; its evidence also gives its difference from the paper's form (`slow`). Added with the onset-weighted
  loss (report/config.py `Budget.cue_onset_weight`), after one seed of a reduced run from the shipped model and
  before any number of the report's own networks;
- a network's retention is the largest delay whose interval excludes 0 (0: none).
The old design of this claim (a probe of the stadium variant after the variant region, where nothing pays for
remembering) stays as 7d (report/retention.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from report.context import FAILS, HOLDS, MIN_EFFECT, OPEN
from report.memory import DelaySummary

CUE_WINDOW = 161
"""Frames per training chunk: the longest delay (100 steps) drove as long as 128 (robot/cue.py, measured), and a
chunk shares one frame with the next."""
LONG_DELAY = 50
"""The delays of the title claim: 1 s and more."""
MARGIN = 0.01
"""How much more gain 7a asks of a slow network than of tau = 1, in the gain's own unit (mean squared error on
the probe's pixels, which runs from 0 to 1): a hundredth of the largest possible difference."""
SHORT_DELAYS = (10, 25)
"""The delays of the learned-tau control's other training drives (7c)."""


@dataclass(frozen=True)
class CueRun:
    """One network of the experiment."""

    label: str
    model: str
    preset: str
    source_preset: str
    """The preset of the report's run it is warm-started from."""
    short: bool = False
    """Trained on drives with delays up to 25 only (7c)."""

    def name(self, seed: int) -> str:
        return f"cue-{self.model}-{self.preset}{'-short' if self.short else ''}-s{seed}"


CUE_RUNS = (
    CueRun("MT-AFA-PredNet, Table 1 tau (1/1.1/1.3)", "mtafa", "table1", "table1"),
    CueRun("MT-AFA-PredNet, slow tau (1/4/16)", "mtafa", "slow", "table1"),
    CueRun("MT-AFA-PredNet, learned tau (from 2)", "mtafa", "learned", "table1"),
    CueRun("MT-AFA-PredNet, tau = 1", "mtafa", "tau1", "tau1"),
    CueRun("MT-AFA-PredNet, slow tau, the cell leaks too (MTRNN form; not the paper's Eq 9)", "mtafa", "slow_cell",
           "table1"),
    CueRun("MT-AFA-PredNet without action (N = 3, capacity-matched)", "mtafa_noaction", "table1", "table1"),
    CueRun("LSTM + action", "lstm_action", "table1", "table1"),
    CueRun("one-layer action ConvLSTM", "convlstm_action", "table1", "table1"),
    CueRun("MT-AFA-PredNet, learned tau, trained on delays <= 25", "mtafa", "learned", "table1", short=True),
)
LAYERED_PRESETS = ("table1", "slow", "learned", "tau1", "slow_cell")
"""The MT-AFA-PredNet networks whose layers are swapped (7b reads slow and learned)."""


def retention(summaries: list[DelaySummary]) -> int:
    """The largest delay whose interval excludes 0 (0 if none)."""
    return max((s.delay_steps for s in summaries if s.excludes_zero), default=0)


def power_control(by_run: dict[str, list[list[DelaySummary]]]) -> bool:
    """Whether some network's interval at the shortest delay lies above 0 in every seed; `by_run` maps a network
    to its per-seed summaries (each a list over delays, shortest first)."""
    return any(seeds and all(s and s[0].excludes_zero for s in seeds) for seeds in by_run.values())


def _at(summaries: list[DelaySummary], delay: int) -> DelaySummary | None:
    return next((s for s in summaries if s.delay_steps == delay), None)


def _long_differences(summaries: list[DelaySummary], ref: list[DelaySummary]) -> tuple[list[float], int]:
    """(the finite gain differences to `ref` at the long delays, how many long delays `summaries` has): one seed."""
    long = [s.delay_steps for s in summaries if s.delay_steps >= LONG_DELAY]
    diffs = [_at(summaries, d).mean - _at(ref, d).mean for d in long if _at(ref, d) is not None]
    return [d for d in diffs if math.isfinite(d)], len(long)


def _mean_or_nan(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def long_delay_difference(seeds: list[list[DelaySummary]], reference: list[list[DelaySummary]]) -> list[float]:
    """Per seed, a network's mean gain minus `reference`'s over the long delays (nan where none is finite)."""
    return [_mean_or_nan(_long_differences(summaries, ref)[0]) for summaries, ref in zip(seeds, reference)]


def title_verdict(candidates: dict[str, list[list[DelaySummary]]], reference: list[list[DelaySummary]],
                  powered: bool) -> tuple[str, dict[str, list[float]]]:
    """7a from the candidates' (slow, learned) and the tau = 1 network's per-seed summaries; also each
    candidate's per-seed mean difference over the long delays."""
    differences: dict[str, list[float]] = {}
    beats: dict[str, bool] = {}
    for name, seeds in candidates.items():
        per_seed = [_long_differences(summaries, ref) for summaries, ref in zip(seeds, reference)]
        differences[name] = [_mean_or_nan(finite) for finite, _ in per_seed]
        beats[name] = bool(per_seed) and all(finite and len(finite) == long and all(d > MARGIN for d in finite)
                                             for finite, long in per_seed)
    if not powered:
        return OPEN, differences
    if any(beats.values()):
        return HOLDS, differences
    if all(np.nanmean(v) <= 0 for v in differences.values() if v):
        return FAILS, differences
    return OPEN, differences


def layer_verdict(shares: dict[str, list[dict[int, list[float]]]],
                  summaries: dict[str, list[list[DelaySummary]]]) -> tuple[str, dict[str, list[tuple[float, float]]]]:
    """7b: per network and seed, (layer 1's share, the top layer's share) averaged over the delays whose gain
    interval excludes 0."""
    pairs: dict[str, list[tuple[float, float]]] = {}
    for name, per_seed in shares.items():
        out = []
        for seed_shares, seed_summaries in zip(per_seed, summaries[name]):
            delays = [s.delay_steps for s in seed_summaries if s.excludes_zero and s.delay_steps in seed_shares]
            values = [seed_shares[d] for d in delays if all(math.isfinite(v) for v in seed_shares[d])]
            if values:
                out.append((float(np.mean([v[0] for v in values])), float(np.mean([v[-1] for v in values]))))
        pairs[name] = out
    seeds = max((len(v) for v in shares.values()), default=0)
    judged = [p for p in pairs.values() if p]
    if not judged or any(len(p) < seeds for p in judged):  # a seed with no delay to judge: no verdict
        return OPEN, pairs
    if all(top > bottom for p in judged for bottom, top in p):
        return HOLDS, pairs
    if np.mean([top - bottom for p in judged for bottom, top in p]) <= 0:
        return FAILS, pairs
    return OPEN, pairs


def learned_tau_verdict(long_taus: list[list[float]], short_taus: list[list[float]]) -> str:
    """7c from each seed's learned taus (bottom first) after drives with delays up to 100 and up to 25."""
    if not long_taus or len(long_taus) != len(short_taus):
        return OPEN
    grew = [lo[-1] > sh[-1] * (1 + MIN_EFFECT) for lo, sh in zip(long_taus, short_taus)]
    if all(grew):
        return HOLDS
    if np.mean([lo[-1] - sh[-1] * (1 + MIN_EFFECT) for lo, sh in zip(long_taus, short_taus)]) <= 0:
        return FAILS
    return OPEN


def measure(model, twins, shares: bool = True) -> dict:
    """A network's side of the experiment on held-out twin drives: per delay its `DelaySummary` (as dicts), its
    retention, each layer's share of the gain (layered MT-AFA-PredNets only) and its time constants."""
    from dataclasses import asdict

    from report.memory import gains_and_shares, memory_gains, summarize

    layered = hasattr(model, "config") and getattr(model.config, "num_layers", 0) > 1 and hasattr(model, "taus")
    if shares and layered:
        gains, layer_shares = gains_and_shares(model, twins)
    else:
        gains, layer_shares = memory_gains(model, twins), None
    summaries = summarize(gains, twins.events)
    out = {"delays": [asdict(s) for s in summaries], "retention": retention(summaries)}
    if layer_shares is not None:
        out["layer_shares"] = {str(d): v for d, v in layer_shares.items()}
    if hasattr(model, "taus"):
        out["taus"] = [float(t) for t in model.taus]
    return out


def summaries_of(entry: dict) -> list[DelaySummary]:
    return [DelaySummary(**d) for d in entry["delays"]]
