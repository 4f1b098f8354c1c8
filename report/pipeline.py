"""The data and models behind the report: one dataset, every model x seed, their held-out evaluation.

Collecting and training are `train.pipeline`'s steps (shared with linetracer-demo); this module says what
the report collects and trains, and evaluates every run per track. Each stage is skipped when its output
is already in the report directory, so an interrupted report resumes and a second `linetracer-report`
on the same directory only redoes the analysis.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from collect.config import CollectConfig
from collect.dataset import Dataset
from model import build_model
from report.config import REPORT_VARIANTS, TAU_PRESETS, TRAINED_MODELS, ReportConfig
from train.config import TrainConfig
from train.evaluate import evaluate_model, load_model
from train.pipeline import QUICK_HORIZON, QUICK_ROLLOUT_EVERY, collect_dataset, train_all

log = logging.getLogger(__name__)

EVAL_HORIZON = QUICK_HORIZON
"""Open-loop rollout length of the report's evaluation (0.2 s); linetracer-eval goes to 25."""
EVAL_ROLLOUT_EVERY = QUICK_ROLLOUT_EVERY


@dataclass(frozen=True)
class RunSpec:
    """One trained model of the report."""

    model: str
    preset: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.model}-{self.preset}-s{self.seed}"


def run_specs(cfg: ReportConfig) -> list[RunSpec]:
    """Every model x seed with the paper's preset, then the other tau presets of MT-AFA-PredNet at the
    first seed (claim 2)."""
    specs = [RunSpec(model, "table1", seed) for seed in cfg.seeds for model in TRAINED_MODELS]
    specs += [RunSpec("mtafa", preset, cfg.seeds[0]) for preset in TAU_PRESETS if preset != "table1"]
    return specs


def collect_data(cfg: ReportConfig) -> tuple[Path, bool]:
    """The report's dataset, and whether this call recorded anything."""
    budget = cfg.budget
    return collect_dataset(CollectConfig(out=str(Path(cfg.out) / "data.zarr"), variants=",".join(REPORT_VARIANTS),
                                         episodes=budget.episodes, steps=budget.steps, seed=cfg.data_seed,
                                         workers=min(cfg.workers, 2), progress=cfg.progress))


def _train_config(cfg: ReportConfig, spec: RunSpec, data: Path) -> TrainConfig:
    budget = cfg.budget
    run_dir = Path(cfg.out) / "runs" / spec.name
    return TrainConfig(data=data, out=run_dir, steps=budget.train_steps, seed=spec.seed, model=spec.model,
                       preset=spec.preset, batch=budget.batch, window=budget.window,
                       eval_every=max(budget.train_steps // 4, 1), log_every=0, rerun="none", threads=1,
                       progress=False)


def train_models(cfg: ReportConfig, data: Path) -> tuple[dict[str, Path], bool]:
    """Train what is not trained yet, `cfg.workers` runs side by side; ({run name: run dir}, whether this
    call trained anything)."""
    configs = {spec.name: _train_config(cfg, spec, data) for spec in run_specs(cfg)}
    trained = train_all(list(configs.values()), processes=cfg.workers, progress=False)
    return {name: Path(c.out) for name, c in configs.items()}, bool(trained)


def evaluate_runs(cfg: ReportConfig, dataset: Dataset, runs: dict[str, Path]) -> tuple[dict, bool]:
    """Per run, per track: every metric of `train.evaluate.evaluate_model` on the run's held-out episodes,
    and copy-last-frame on the same episodes; cached in DIR/evaluation.json, keyed by checkpoint step.
    Also whether this call evaluated anything."""
    cache_path = Path(cfg.out) / "evaluation.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    if cache.get("fingerprint") != dataset.fingerprint():
        cache = {"fingerprint": dataset.fingerprint(), "runs": {}}
    evaluated = False
    copy_last_of: dict[tuple[int, ...], dict] = {}  # runs of one seed share their held-out episodes
    for name, run_dir in runs.items():
        model, ckpt = load_model(run_dir)
        entry = cache["runs"].get(name)
        if entry and entry["step"] == int(ckpt["step"]):
            continue
        evaluated = True
        val = [int(e) for e in ckpt["split"]["val"]]
        per_track, copy_last = {}, {}
        reference = build_model("copy_last", model.config)
        for track in dataset.variants:
            ids = [e for e in val if dataset.episode_variants[e] == track]
            if ids:
                per_track[track] = evaluate_model(model, dataset, ids, EVAL_HORIZON, EVAL_ROLLOUT_EVERY)
                if tuple(ids) not in copy_last_of:
                    copy_last_of[tuple(ids)] = evaluate_model(reference, dataset, ids, EVAL_HORIZON,
                                                              EVAL_ROLLOUT_EVERY)
                copy_last[track] = copy_last_of[tuple(ids)]
        cache["runs"][name] = {"step": int(ckpt["step"]), "val_episodes": val, "tracks": per_track,
                               "copy_last": copy_last}
        cache_path.write_text(json.dumps(cache, indent=1))
        log.info("evaluated %s", name)
    return cache, evaluated
