"""The data and models behind the report: one dataset, every model x seed, their held-out evaluation.

Collecting and training are `train.pipeline`'s steps (shared with linetracer-demo); this module says what
the report collects and trains, and evaluates every run per track. Each stage is skipped when its output
is already in the report directory, so an interrupted report resumes and a second `linetracer-report`
on the same directory only redoes the analysis.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import torch

from collect.config import CollectConfig
from collect import open_dataset
from collect.dataset import Dataset
from model import build_model
from report.config import MODEL_HEADS, REPORT_VARIANTS, SECTION42_PRESET, TAU_PRESETS, TRAINED_MODELS, ReportConfig
from train.checkpoint import load_checkpoint
from train.config import TrainConfig
from train.checkpoint import load_model
from train.evaluate import evaluate_model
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
    """Every model x seed with the paper's preset, then MT-AFA-PredNet with the other tau presets (claim 2)
    and with section 4.2's 2-layer preset (claims 3 and 7), at every seed."""
    specs = [RunSpec(model, "table1", seed) for seed in cfg.seeds for model in TRAINED_MODELS]
    specs += [RunSpec("mtafa", preset, seed) for seed in cfg.seeds
              for preset in (*TAU_PRESETS, SECTION42_PRESET) if preset != "table1"]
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
                       preset=spec.preset, head=MODEL_HEADS.get(spec.model, ""), batch=budget.batch,
                       window=budget.window,
                       eval_every=max(budget.train_steps // budget.validations, 1), log_every=0, rerun="none",
                       threads=1, progress=False)


def train_models(cfg: ReportConfig, data: Path) -> tuple[dict[str, Path], bool]:
    """Train what is not trained yet, `cfg.workers` runs side by side; ({run name: run dir}, whether this
    call trained anything)."""
    configs = {spec.name: _train_config(cfg, spec, data) for spec in run_specs(cfg)}
    trained = train_all(list(configs.values()), processes=cfg.workers, progress=False)
    return {name: Path(c.out) for name, c in configs.items()}, bool(trained)


def evaluated_runs(runs: dict[str, Path]) -> dict[str, Path]:
    """The runs of claims 1 and 6's tables: every model with the paper's preset. The other presets are
    read through their representations only (claims 2, 3, 7)."""
    return {name: path for name, path in runs.items() if name.split("-")[1] == "table1"}


def evaluate_runs(cfg: ReportConfig, dataset: Dataset, runs: dict[str, Path]) -> tuple[dict, bool]:
    """Per run of `evaluated_runs`, per track: every metric of `train.evaluate.evaluate_model` on the run's
    held-out episodes, and copy-last-frame on the same episodes, `cfg.workers` runs side by side (spawned
    processes of one torch thread); cached in DIR/evaluation.json, keyed by checkpoint step. Also whether
    this call evaluated anything."""
    cache_path = Path(cfg.out) / "evaluation.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    if cache.get("fingerprint") != dataset.fingerprint():
        cache = {"fingerprint": dataset.fingerprint(), "runs": {}}
    todo = {}
    for name, run_dir in evaluated_runs(runs).items():
        entry = cache["runs"].get(name)
        if not (entry and entry["step"] == int(load_checkpoint(run_dir)["step"])):
            todo[name] = run_dir
    if not todo:
        return cache, False
    data = dataset.path
    if cfg.workers == 1:
        done = ((name, _evaluate_run(data, run_dir)) for name, run_dir in todo.items())
        for name, entry in done:
            _store(cache, cache_path, name, entry)
        return cache, True
    with ProcessPoolExecutor(min(cfg.workers, len(todo)), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_evaluate_run, data, run_dir): name for name, run_dir in todo.items()}
        for future in as_completed(futures):
            _store(cache, cache_path, futures[future], future.result())
    return cache, True


def _store(cache: dict, path: Path, name: str, entry: dict) -> None:
    cache["runs"][name] = entry
    path.write_text(json.dumps(cache, indent=1))
    log.info("evaluated %s", name)


def _evaluate_run(data, run_dir: Path) -> dict:
    """One run's entry of the evaluation cache (a spawned worker's whole job)."""
    torch.set_num_threads(1)
    dataset = open_dataset(data)
    model, ckpt = load_model(run_dir)
    val = [int(e) for e in ckpt["split"]["val"]]
    per_track, copy_last = {}, {}
    reference = build_model("copy_last", model.config)
    for track in dataset.variants:
        ids = [e for e in val if dataset.episode_variants[e] == track]
        if ids:
            per_track[track] = evaluate_model(model, dataset, ids, EVAL_HORIZON, EVAL_ROLLOUT_EVERY)
            copy_last[track] = evaluate_model(reference, dataset, ids, EVAL_HORIZON, EVAL_ROLLOUT_EVERY)
    return {"step": int(ckpt["step"]), "val_episodes": val, "tracks": per_track, "copy_last": copy_last}
