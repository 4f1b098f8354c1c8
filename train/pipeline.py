"""Collect -> train -> evaluate, once: the steps `linetracer-demo` (live/demo.py) and `linetracer-report`
(report/pipeline.py) share.

Each step is the project's own command code (`collect.runner.run`, `train.trainer.run`,
`train.evaluate`) called in-process, so what a command does here a user can do with `linetracer-collect`,
`linetracer-train` and `linetracer-eval` (`commandline.command_line` prints those command lines from the
configs). Finished work is kept:
a dataset with every episode is not recorded again, a run whose checkpoint has reached its steps is not
trained again, a shorter one resumes.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

from collect.config import CollectConfig
from collect.runner import run as collect
from train.checkpoint import CHECKPOINT_NAME, load_checkpoint
from train.config import TrainConfig
from train.threads import available_cores, resolve_threads
from train.trainer import TrainResult
from train.trainer import run as train

log = logging.getLogger(__name__)

# A cheaper evaluation than linetracer-eval's default (horizon 25, a start every 25 steps) for the
# commands that score many models on the way to something else: the open-loop rollouts are stepped at
# batch 1 and cost most of an evaluation; 10 steps (0.2 s) from every 50th frame still shows how a
# rollout degrades.
QUICK_HORIZON = 10
QUICK_ROLLOUT_EVERY = 50


def collect_dataset(cfg: CollectConfig) -> tuple[Path, bool]:
    """Record what `cfg` asks for (what is already in `cfg.out` is kept); (the dataset, whether this call
    recorded anything)."""
    summary = collect(cfg)
    return Path(cfg.out), summary["recorded_now"]["episodes"] > 0


def is_trained(cfg: TrainConfig) -> bool:
    """Whether `cfg.out` holds a checkpoint that has reached `cfg.steps`."""
    path = Path(cfg.out) / CHECKPOINT_NAME
    return path.exists() and int(load_checkpoint(path)["step"]) >= cfg.steps


def side_by_side(runs: int, processes: int = 0) -> tuple[int, int]:
    """(processes, torch threads each) for `runs` trainings: `processes` if >= 1, else one per available
    core (at most one per run); threads as train/threads.py shares the cores among them (1 each on 2 cores)."""
    if processes < 0:
        raise ValueError(f"processes must be >= 0 (0: automatic), got {processes}")
    processes = processes or available_cores()
    processes = max(min(processes, runs), 1)
    return processes, resolve_threads(0, processes)


def train_all(configs: Sequence[TrainConfig], processes: int = 0, progress: bool = True) -> dict[Path, TrainResult]:
    """Train every config not trained yet (`is_trained`), `processes` at a time (0: `side_by_side`'s choice);
    a run with a checkpoint short of its steps resumes. Returns {run dir: result} of what this call trained.

    Side by side, each run is a spawned process (a forked child would inherit this process's torch thread
    pool) with the threads `side_by_side` gives it where its config says 0 (automatic), and no progress bar
    of its own: `progress` shows one over the runs instead."""
    todo = [dataclasses.replace(c, resume=(Path(c.out) / CHECKPOINT_NAME).exists())
            for c in configs if not is_trained(c)]
    if not todo:
        return {}
    processes, threads = side_by_side(len(todo), processes)
    log.info("training %d of %d runs, %d at a time, %d torch thread(s) each", len(todo), len(configs),
             processes, threads)
    if processes == 1:
        return {Path(c.out): train(c) for c in todo}
    todo = [dataclasses.replace(c, threads=c.threads or threads, progress=False) for c in todo]
    results: dict[Path, TrainResult] = {}
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(train, c): Path(c.out) for c in todo}
        for future in tqdm(as_completed(futures), total=len(futures), unit="run", desc="train",
                           disable=not progress):
            results[futures[future]] = future.result()
    return {Path(c.out): results[Path(c.out)] for c in todo}  # in the configs' order
