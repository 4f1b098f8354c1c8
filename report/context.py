"""What every claim of the report shares: the `Claim` it fills, the `Context` of data, models and traces it
reads, and the verdict rule over seeds.

Verdict rules are fixed before any number is seen, and printed with each claim:
- a comparison over seeds "holds" when every seed goes the claimed way (by at least MIN_EFFECT, 1%),
  "does not hold" when the mean goes the other way, and is "inconclusive" in between;
- single-model claims say how many seeds they rest on.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from collect.dataset import Dataset
from report import analysis
from train.internals import SequenceInternals
from report.config import ReportConfig
from train.checkpoint import load_model

HOLDS, FAILS, OPEN = "holds", "does not hold", "inconclusive"
MIN_EFFECT = 0.01
"""A ratio must be below 1 - MIN_EFFECT to count as lower: a 0.1% difference is no finding."""
TRACE_BATCH = 24
"""Episodes stepped together when traces are made (one batch costs little more than one episode)."""


@dataclass
class Claim:
    number: int
    title: str
    paper: str
    verdicts: list[tuple[str, str, str]] = field(default_factory=list)
    """(statement, verdict, the numbers it rests on)."""
    uses: str = ""
    """Which trained networks (model, preset: number of layers, seeds) the claim reads."""
    body: list[str] = field(default_factory=list)
    """Markdown: tables, figure links, notes."""
    numbers: dict = field(default_factory=dict)


@dataclass
class Context:
    cfg: ReportConfig
    dataset: Dataset
    runs: dict[str, Path]
    evaluation: dict
    figure_dir: Path
    delay: dict = field(default_factory=dict)
    """The delay-compensation drives of `report.delay.run_delays` (section 8)."""
    cue: dict = field(default_factory=dict)
    """The cue-delay networks' measurements (`report.cue_stage.measure_cue`, claim 7)."""
    activity: dict = field(default_factory=dict)
    """{run: `train.activity.layer_activity`}, filled by `report.layers.run_activity`."""
    _models: dict = field(default_factory=dict)
    _traces: dict = field(default_factory=dict)

    def run_name(self, model: str, seed: int, preset: str = "table1") -> str:
        return f"{model}-{preset}-s{seed}"

    def model(self, name: str) -> tuple[torch.nn.Module, dict]:
        if name not in self._models:
            self._models[name] = load_model(self.runs[name])
        return self._models[name]

    def val_episodes(self, name: str, track: str | None = None) -> list[int]:
        ids = [int(e) for e in self.model(name)[1]["split"]["val"]]
        return [e for e in ids if track is None or self.dataset.episode_variants[e] == track]

    def example_episode(self, name: str, track: str) -> tuple[str, int]:
        """(track, episode): the run's first held-out episode of `track`, or of the first track if none."""
        if not self.val_episodes(name, track):
            track = self.dataset.variants[0]
        return track, self.val_episodes(name, track)[0]

    def train_episodes(self, name: str) -> list[int]:
        return [int(e) for e in self.model(name)[1]["split"]["train"]]

    def trace(self, name: str, episode: int) -> SequenceInternals:
        return self.traces(name, [episode])[0]

    def traces(self, name: str, episodes: list[int]) -> list[SequenceInternals]:
        """The run's traces of `episodes` over the budget's analysis steps; the missing ones are stepped
        TRACE_BATCH at a time."""
        missing = [e for e in episodes if (name, e) not in self._traces]
        for i in range(0, len(missing), TRACE_BATCH):
            chunk = missing[i:i + TRACE_BATCH]
            for e, tr in zip(chunk, analysis.trace_batch(self.model(name)[0], [self.dataset.episode(e) for e in chunk],
                                                         self.cfg.budget.analysis_steps)):
                self._traces[(name, e)] = tr
        return [self._traces[(name, e)] for e in episodes]

    def forget_traces(self) -> None:
        self._traces.clear()


def seed_comparison(ratios: list[float]) -> str:
    """Verdict on "a < b" from the per-seed ratios a / b: holds when every seed is lower by MIN_EFFECT."""
    if all(r < 1 - MIN_EFFECT for r in ratios):
        return HOLDS
    if float(np.mean(ratios)) >= 1:
        return FAILS
    return OPEN


def ratio_text(ratios: list[float]) -> str:
    return f"{np.mean(ratios):.3f}x (seeds {', '.join(f'{r:.3f}' for r in ratios)})"


def mean_sd(values: list[float], scale: float = 1.0, digits: int = 2) -> str:
    v = np.asarray(values) * scale
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}" if len(v) > 1 else f"{v.mean():.{digits}f}"


def overall(tracks: dict, metric: str) -> float:
    """Frame-weighted mean over tracks."""
    n = np.array([t["frames"]["scored"] for t in tracks.values()], dtype=float)
    v = np.array([t[metric] for t in tracks.values()])
    return float((n * v).sum() / n.sum())
