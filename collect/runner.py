"""`run(cfg)`: record the episodes a `CollectConfig` asks for into its store, resuming what is there.

Episodes are recorded in `workers` spawned processes (PyBullet and fork do not mix), each keeping its
own physics clients, while this process, the only writer, commits what they send back: in plan order,
holding back episodes that finish before an earlier one, and committing together the ones that are
ready together (zarr's cost per write, not per byte, dominates). So even one worker helps: recording
and writing overlap. `workers=0` records in this process. Either way the arrays are the same: an
episode depends only on its task.

Ctrl-C (SIGINT) is the writer's: the workers ignore it, a commit under way finishes first, the episodes
already received are committed, the workers are ended, and `run` raises `CollectInterrupted` saying how
many episodes the dataset holds; the same config resumes from there.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor

from tqdm import tqdm

from collect import keys
from collect.config import CollectConfig, EpisodeTask, new_run, plan_episodes, planned, reconcile
from collect.dataset import open_dataset
from collect.inspect import summarize
from collect.keys import DatasetError
from collect.record import EpisodeRecord, start_worker
from collect.store import as_location, is_vacant, remove_dataset
from collect.twins import TWIN_VARIANT, wants_twins
from collect.writer import StoreWriter
from commandline import interrupts_held

log = logging.getLogger(__name__)

Recorder = Callable[[EpisodeTask], EpisodeRecord]

COMMIT_FRAMES = 16384
"""Episodes are committed together once they hold this many frames (~3 MB in memory) or
`CollectConfig.commit_interval_s` has passed since the last commit. A commit's CPU cost is mostly zarr's
work per array and chunk (~40 ms for the 23 arrays measured before the six track facts, plus ~6 ms per
1000 frames), and the writer shares the cores with the workers: fewer, larger commits leave them more."""


# Fault hooks for the tests of tests/collect/test_cli.py, read after every commit: with one set to N, the
# writer, right after its Nth commit, dies as under SIGKILL (no cleanup, no final commit; exit status
# 137 = 128 + SIGKILL), or is interrupted as by Ctrl-C (KeyboardInterrupt; the command exits 130).
KILL_AFTER_COMMITS = "LINETRACER_FAULT_AFTER_COMMITS"
INTERRUPT_AFTER_COMMITS = "LINETRACER_INTERRUPT_AFTER_COMMITS"


class CollectInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped `run` after the writer committed what it had: `committed` of the `planned` episodes
    are in the dataset at `path`, and running the same config again records the rest."""

    def __init__(self, path, committed: int, planned: int) -> None:
        super().__init__(f"{committed} of {planned} episodes committed to {path}")
        self.path, self.committed, self.planned = path, committed, planned


def initial_vocab() -> dict[str, list[str]]:
    from robot import BRANCHES

    return {
        keys.VOCAB_VARIANT: list(keys.INITIAL_TRACK_VOCAB),
        keys.VOCAB_TRACK: list(keys.INITIAL_TRACK_VOCAB),
        keys.VOCAB_LINE: ["main"],
        keys.VOCAB_JUNCTION: [],
        keys.VOCAB_BRANCH: list(BRANCHES),
    }


def open_or_create(cfg: CollectConfig) -> StoreWriter:
    """The writer for cfg.out: a new store, or the existing one reconciled with cfg (see `reconcile`).
    A new store records twins when cfg lists the cue_delay variant; cue_delay episodes into a store that
    records none are a DatasetError."""
    path = as_location(cfg.out)
    if cfg.overwrite:
        remove_dataset(path)
    if is_vacant(path):
        twins = wants_twins(cfg.variant_names)
        attrs = {
            "keys": {
                keys.DATA_GROUP: [*keys.DATA_SPECS, *(keys.TWIN_DATA_SPECS if twins else ())],
                keys.META_GROUP: [keys.EPISODE_ENDS, *keys.META_SPECS, *keys.TRACK_FACT_SPECS,
                                  *(keys.TWIN_META_SPECS if twins else ())],
            },
            "vocab": initial_vocab(),
            "runs": [new_run(cfg)],
        }
        return StoreWriter.create(path, attrs, twins=twins)
    writer = StoreWriter.open(path)
    try:
        if wants_twins(cfg.variant_names) and not writer.has_twins:
            raise DatasetError(
                f"{path}: records no twin drives (created without the {TWIN_VARIANT} variant), which {TWIN_VARIANT} "
                "episodes need; record them into a new dataset, or pass --overwrite"
            )
        runs = writer.attrs["runs"]
        updated = reconcile(path, runs, writer.num_episodes, cfg)
        if updated != runs:
            writer.update_attrs({"runs": updated})
    except BaseException:
        writer.close()
        raise
    return writer


def start_pool(workers: int, warm_up: Callable[[list[EpisodeTask]], None] | None,
               tasks: list[EpisodeTask]) -> ProcessPoolExecutor:
    """`workers` spawned processes (PyBullet and fork do not mix), started now rather than at the first
    episode; each ignores Ctrl-C and runs `warm_up` on one task per (run, variant) of `tasks` as it
    starts (`collect.record.start_worker`)."""
    firsts = list({(t.run, t.variant): t for t in reversed(tasks)}.values())[::-1]
    # An executor, not a Pool: a worker that dies raises BrokenProcessPool instead of hanging.
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=start_worker, initargs=(warm_up, firsts))
    for _ in range(workers):  # the executor spawns a process per submit while none is idle
        pool.submit(int)
    return pool


def record_batches(tasks: list[EpisodeTask], workers: int, recorder: Recorder, backend: str = "process",
                   ray_address: str | None = None, warm_up: Callable[[list[EpisodeTask]], None] | None = None,
                   pool: ProcessPoolExecutor | None = None) -> Iterator[list[EpisodeRecord]]:
    """Records of `tasks` in plan order, in batches: each batch is the next record plus those after
    it that are already done, so the writer commits them at once. `workers` 0 records in this process.
    The process backend uses `pool` (see `start_pool`; the caller shuts it down) or a pool of its own
    whose workers run `warm_up(tasks)` as they start."""
    if not tasks:
        return
    if backend == "ray":
        yield from _ray_batches(tasks, workers, recorder, ray_address)
        return
    if workers == 0:
        for task in tasks:
            yield [recorder(task)]
        return
    own = pool is None
    if own:
        pool = start_pool(min(workers, len(tasks)), warm_up, tasks)
    in_flight = max(2 * workers, 4)  # enough to keep every worker busy behind a slow episode
    pending: deque[Future] = deque()
    queue = iter(tasks)
    try:
        while True:
            for task in itertools.islice(queue, in_flight - len(pending)):
                pending.append(pool.submit(recorder, task))
            if not pending:
                return
            batch = [pending.popleft().result()]  # a failure here has nothing before it to commit
            while pending and pending[0].done() and pending[0].exception() is None:
                batch.append(pending.popleft().result())
            yield batch  # a failed episode behind these raises next round, after they are committed
    finally:
        # The futures still pending are cancelled by the pool's own thread (shutdown's cancel_futures; the
        # shared pool's in `_record`), never here: one cancelled from this thread stays among the pool's work
        # items, and when Ctrl-C ends the workers, the pool marks every item failed, and fails itself
        # (InvalidStateError) on the cancelled one, with a traceback.
        if own:
            # Not waiting: the workers exit (closing their physics clients) while the writer commits.
            pool.shutdown(wait=False, cancel_futures=True)


def run(cfg: CollectConfig, recorder: Recorder | None = None) -> dict:
    """Record what `cfg` asks for into `cfg.out`; returns the dataset summary (see `summarize`) with
    what this call recorded under "recorded_now". `recorder` replaces the env (tests pass fakes)."""
    own_recorder = recorder is None
    warm_up = None
    if own_recorder:
        from collect.record import record_episode as recorder
        from collect.record import warm_up
    try:
        recorded = _record(cfg, recorder, warm_up)
    finally:
        if own_recorder and cfg.workers == 0:
            from collect.record import close_envs

            close_envs()
    summary = summarize(open_dataset(cfg.out))
    summary["recorded_now"] = recorded
    return summary


def _record(cfg: CollectConfig, recorder: Recorder, warm_up: Callable[[list[EpisodeTask]], None] | None) -> dict:
    t0 = time.perf_counter()
    pool = None
    before = set(multiprocessing.active_children())
    if cfg.backend == "process" and cfg.workers > 0 and (cfg.overwrite or is_vacant(as_location(cfg.out))):
        # A new store will record every episode of cfg: spawn the workers first, so they start (imports,
        # envs) while the store is created. (Elsewhere the store decides what is left, possibly nothing.)
        tasks = plan_episodes([{"config": cfg.dataset_config()}])
        pool = start_pool(min(cfg.workers, len(tasks)), warm_up, tasks)
    try:
        return _record_into_store(cfg, recorder, warm_up, pool, t0)
    except KeyboardInterrupt:
        _end_workers(before)
        raise
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)  # the workers exit while the summary is made


def _end_workers(before: set) -> None:
    """End the recording workers now, mid-episode (after Ctrl-C: the command stops, and what they were
    recording is lost anyway), leaving no process behind. They are this process's children that were not
    running `before` (ProcessPoolExecutor names its processes nowhere public), so a child that another
    thread of the caller started meanwhile would be ended too."""
    workers = [p for p in multiprocessing.active_children() if p not in before]
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join()


def _record_into_store(cfg: CollectConfig, recorder: Recorder, warm_up: Callable[[list[EpisodeTask]], None] | None,
                       pool: ProcessPoolExecutor | None, t0: float) -> dict:
    frames, commits, first = 0, 0, None
    writer = open_or_create(cfg)
    try:
        with writer:
            runs = writer.attrs["runs"]
            todo = plan_episodes(runs)[writer.num_episodes:]
            if not todo:
                log.info("%s: complete (%d episodes); nothing to do", writer.path, writer.num_episodes)
            elif writer.num_episodes:
                log.info("%s: %d of %d episodes already committed; recording the other %d",
                         writer.path, writer.num_episodes, planned(runs), len(todo))
            bar = tqdm(total=planned(runs), initial=writer.num_episodes, unit="episode", desc="collect",
                       disable=not cfg.progress or not todo, dynamic_ncols=True)
            pending: list[EpisodeRecord] = []
            last_commit = time.perf_counter()

            def commit() -> None:
                nonlocal commits, last_commit
                records = pending[:]
                pending.clear()  # a failing append is not retried by the flush below
                with interrupts_held():
                    writer.append(records)
                commits += 1
                last_commit = time.perf_counter()
                if os.environ.get(KILL_AFTER_COMMITS) == str(commits):
                    os._exit(137)
                if os.environ.get(INTERRUPT_AFTER_COMMITS) == str(commits):
                    raise KeyboardInterrupt

            with bar:
                try:
                    # Closed on the way out, not when collected: its finally stops the recording.
                    with contextlib.closing(record_batches(todo, cfg.workers, recorder, cfg.backend,
                                                           cfg.ray_address, warm_up, pool)) as batches:
                        for batch in _checked(batches, todo):
                            pending.extend(batch)
                            frames += sum(len(r) for r in batch)
                            if first is None:  # what setup (spawning, building tracks) cost, for the benchmark
                                first = (time.perf_counter() - t0, frames)
                            # A commit costs tens of ms of the writer's CPU whatever its size: gather episodes
                            # into commits of COMMIT_FRAMES or commit_interval_s, whichever comes first.
                            if (sum(len(r) for r in pending) >= COMMIT_FRAMES
                                    or time.perf_counter() - last_commit >= cfg.commit_interval_s):
                                commit()
                            bar.set_postfix(frames_per_s=f"{frames / max(time.perf_counter() - t0, 1e-9):.0f}", refresh=False)
                            bar.update(len(batch))
                finally:
                    if pending:  # also when an episode failed: the ones recorded before it are kept
                        commit()
    except KeyboardInterrupt as interrupt:  # after the flush above and the writer's close
        if isinstance(interrupt, CollectInterrupted):
            raise
        raise CollectInterrupted(writer.path, writer.num_episodes, planned(writer.attrs["runs"])) from None
    return {
        "episodes": len(todo), "frames": frames, "commits": commits, "seconds": round(time.perf_counter() - t0, 3),
        "first_commit": {"seconds": round(first[0], 3), "frames": first[1]} if first else None,
    }


def _checked(batches: Iterable[list[EpisodeRecord]], tasks: list[EpisodeTask]) -> Iterator[list[EpisodeRecord]]:
    """Pass batches through, checking that each record belongs to the task at its position."""
    expected = iter(tasks)
    for batch in batches:
        for record in batch:
            task = next(expected)
            if record.episode_index != task.episode_index or record.run != task.run:
                raise RuntimeError(f"recorder returned episode {record.episode_index} for task {task.episode_index}")
        yield batch


RAY_MISSING = "--backend ray needs Ray: pip install 'linetracer[ray]' (or pip install ray)"


def _ray_batches(tasks: list[EpisodeTask], workers: int, recorder: Recorder,
                 address: str | None) -> Iterator[list[EpisodeRecord]]:
    """`record_batches` on Ray: each episode a task (one physics client per worker process, kept between
    its tasks), at most 2 x `workers` in flight, results taken in plan order."""
    try:
        import ray
    except ImportError:
        raise DatasetError(RAY_MISSING) from None
    started = not ray.is_initialized()
    if started:
        # A local instance sized to --workers, or the cluster at `address`; its worker logs (PyBullet's
        # banners) stay in Ray's log files.
        kwargs = {"num_cpus": workers} if address is None else {"address": address}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    remote = ray.remote(num_cpus=1, max_retries=0)(recorder)
    in_flight = max(2 * workers, 4)
    pending: deque = deque()
    queue = iter(tasks)
    try:
        while True:
            for task in itertools.islice(queue, in_flight - len(pending)):
                pending.append(remote.remote(task))
            if not pending:
                return
            batch = [ray.get(pending.popleft())]
            while pending and ray.wait([pending[0]], timeout=0)[0]:
                try:
                    batch.append(ray.get(pending[0]))
                except Exception:  # raised again next round, once the batch before it is committed
                    break
                pending.popleft()
            yield batch
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
