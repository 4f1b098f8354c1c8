"""`linetracer-bench collect`: dataset collection throughput (frames/s) for 1 and 2 workers, against the
raw control-step rate (`Simulator.step` + `observe` + `LineFollower.act`: no env, no writing) and
against what the machine itself gives two processes at once.

    linetracer-bench collect --episodes 8 --steps 1000 --rounds 5 --pairs 40

Goals: single-worker collection within 15% of the raw rate; 2 workers >= 1.8x one worker.
This machine's speed drifts by +-20% over seconds (other tenants), more than the effects measured, so:

- Single worker: a worker's whole job per episode (env reset and steps, recording, stacking, pickling
  the record) is timed against the raw loop on the same line with the same controller seed, back to
  back in this process, `--pairs` times; the verdict is the median of those paired ratios. (The writer
  runs in the parent, on the other core.) The rounds' "sustained / raw" column cross-checks it.
- Two workers: each round collects the same dataset with 1 and with 2 workers, one after the other;
  the verdict is the median over rounds of the round's 2-worker / 1-worker end-to-end ratio. "End to
  end" is frames over the whole `collect.run` (spawning workers, building tracks, writing, the final
  summary); "sustained" leaves out the time to the first commit, i.e. the setup. The "parallel raw"
  rows run the raw loop in 1 and in W processes at once (started together at a barrier): their ratio is
  the most W workers of anything CPU-bound gain on these cores at that moment.

Each round's raw rate is the faster of the loop in this process and in one fresh spawned process (like
a worker). The estimate from each measurement's fastest round (the least disturbed, as `timeit` reads
it) is printed beside the medians. `--backends process,ray` adds the Ray backend's rows and its
overhead per episode against the process backend with the same workers.
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import shutil
import statistics
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from collect.config import DEFAULT_VARIANTS, CollectConfig, controller_config
from commandline import run_command

GOAL_SINGLE = 0.85
GOAL_SPEEDUP = 1.8


@dataclass(frozen=True)
class BenchConfig:
    """Collection throughput for several worker counts against the raw control-step rate."""

    variants: str = DEFAULT_VARIANTS
    """Comma-separated variants to record."""
    episodes: int = 8
    """Episodes per variant in each measured collection."""
    steps: int = 1000
    """Steps per episode."""
    workers: str = "1,2"
    """Comma-separated worker counts to measure (0: record in the writing process)."""
    backends: str = "process"
    """Comma-separated backends to measure: process, ray (Ray tasks on a local instance of --workers CPUs,
    started before the clock runs; its start-up time is printed apart)."""
    raw_steps: int = 3000
    """Control steps per variant for the raw rate (and per process for the parallel raw rows)."""
    rounds: int = 5
    """Rounds of the collections and raw rates; the 2-worker verdict is the median over rounds."""
    pairs: int = 40
    """Paired episodes for the recording overhead (0: skip): each pair times one recorded episode and the
    raw loop over the same steps with the same controller seed, back to back in this process."""
    parallel_raw: bool = True
    """Also run the raw loop in 1 and in W processes at once (the machine's own ceiling for W workers)."""
    out: str | None = None
    """Directory for the benchmark datasets (a temporary one, deleted afterwards, by default)."""

    def __post_init__(self) -> None:
        CollectConfig(out="unused", variants=self.variants, episodes=self.episodes, steps=self.steps)
        try:
            counts = [int(w) for w in self.workers.split(",")]
        except ValueError:
            raise ValueError(f"BenchConfig.workers must be comma-separated integers, got {self.workers!r}") from None
        if not counts or min(counts) < 0:
            raise ValueError(f"BenchConfig.workers must be integers >= 0, got {self.workers!r}")
        backends = self.backends.split(",")
        if not backends or any(b not in ("process", "ray") for b in backends):
            raise ValueError(f"BenchConfig.backends must be comma-separated process/ray, got {self.backends!r}")
        if "ray" in backends and min(counts) < 1:
            raise ValueError("BenchConfig.workers must be >= 1 for the ray backend")
        if self.raw_steps < 1:
            raise ValueError(f"BenchConfig.raw_steps must be >= 1, got {self.raw_steps}")
        if self.pairs < 0:
            raise ValueError(f"BenchConfig.pairs must be >= 0, got {self.pairs}")
        if self.rounds < 1:
            raise ValueError(f"BenchConfig.rounds must be >= 1, got {self.rounds}")

    @property
    def worker_counts(self) -> list[int]:
        return [int(w) for w in self.workers.split(",")]


def _bare_steps(sim, follower, steps: int) -> None:
    """The raw control step, `steps` times: observe -> act -> step (no env, no recording)."""
    for _ in range(steps):
        obs = sim.observe()
        sim.step(follower.act(obs.image, obs.line_sensors))


def _raw_loop(variants: Sequence[str], steps: int, barrier=None) -> tuple[float, float]:
    """(wall s, CPU s) of `steps` bare control steps observe -> act -> step on each of `variants`;
    the simulators are built before `barrier` (if any) is passed and the clock starts."""
    from robot import LineFollower, Simulator, make_track

    sims = [Simulator(make_track(name, seed=0)) for name in variants]
    try:
        followers = [LineFollower(controller_config(True), s.config.car, s.config.camera, seed=0) for s in sims]
        if barrier is not None:
            barrier.wait()
        t0, c0 = time.perf_counter(), time.process_time()
        for sim, follower in zip(sims, followers):
            _bare_steps(sim, follower, steps)
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        for sim in sims:
            sim.close()


def raw_step_rate(variants: Sequence[str], steps: int) -> tuple[float, float]:
    """Control steps per second (wall, and CPU) of the bare loop observe -> act -> step, over `variants`."""
    wall, cpu = _raw_loop(variants, steps)
    return steps * len(variants) / wall, steps * len(variants) / cpu


def _raw_child(variants: list[str], steps: int, barrier, results) -> None:
    results.put(_raw_loop(variants, steps, barrier)[0])


def parallel_raw_rate(variants: Sequence[str], steps: int, processes: int) -> float:
    """Frames/s of `processes` spawned processes running the raw loop at once, started together."""
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(processes), ctx.Queue()
    procs = [ctx.Process(target=_raw_child, args=(list(variants), steps, barrier, results)) for _ in range(processes)]
    for proc in procs:
        proc.start()
    try:
        walls = [results.get(timeout=600) for _ in procs]
    finally:
        for proc in procs:
            proc.join(timeout=60)
    return processes * steps * len(variants) / max(walls)


def paired_overhead(variants: Sequence[str], steps: int, pairs: int) -> list[float]:
    """Per pair, the recording rate over the raw rate: one episode of `collect.record.record_episode`
    (env reset and steps, the per-step recording, stacking the arrays, pickling the record as a worker
    sends it) against the raw loop over as many steps on the same track with the same controller seed
    (the car drives the same line), back to back, the order alternating. Pairs taken a second apart see
    the same load on the machine, so their ratio is steady where whole collections minutes apart are not."""
    import math
    import pickle

    from collect.config import new_run, plan_episodes
    from collect.record import close_envs, record_episode, warm_up
    from robot import LineFollower, Simulator, make_track

    per_variant = math.ceil(pairs / len(variants))
    tasks = plan_episodes([new_run(CollectConfig(out="unused", variants=",".join(variants), episodes=per_variant,
                                                 steps=steps))])[:pairs]
    warm_up(tasks)
    sims = {name: Simulator(make_track(name, seed=0)) for name in variants}
    try:
        def raw(task, n: int) -> float:
            sim = sims[task.variant]
            sim.reset()
            follower = LineFollower(controller_config(task.explore), sim.config.car, sim.config.camera,
                                    seed=task.controller_seed)
            t0 = time.perf_counter()
            _bare_steps(sim, follower, n)
            return (time.perf_counter() - t0) / n

        def recorded(task) -> tuple[float, int]:
            t0 = time.perf_counter()
            record = record_episode(task)
            pickle.dumps(record, protocol=pickle.HIGHEST_PROTOCOL)
            return (time.perf_counter() - t0) / len(record), len(record)

        for task in tasks[: len(variants)]:  # one untimed pass: first-visit costs of both paths
            raw(task, steps)
            recorded(task)
        ratios = []
        for i, task in enumerate(tasks):
            if i % 2:
                rec_s, n = recorded(task)
                raw_s = raw(task, n)
            else:
                raw_s = raw(task, steps)
                rec_s, n = recorded(task)
            ratios.append(raw_s / rec_s)
        return ratios
    finally:
        for sim in sims.values():
            sim.close()
        close_envs()


def _cpu_s() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its finished children."""
    me, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, children.ru_utime + children.ru_stime


def run(cfg: BenchConfig) -> list[dict]:
    """The paired ratios, then every row of every round: the raw rate in this process, then per process
    count n the raw loop in n processes at once and the collections with n workers (each backend)."""
    variants = cfg.variants.split(",")
    counts = cfg.worker_counts
    rows = []
    if cfg.pairs:
        ratios = paired_overhead(variants, cfg.steps, cfg.pairs)
        rows.append({"round": -1, "kind": "paired", "mode": "recording / raw, paired episodes", "ratios": ratios})
    root = Path(cfg.out) if cfg.out else Path(tempfile.mkdtemp(prefix="linetracer-bench-collect-"))
    try:
        for k in range(cfg.rounds):
            rate, per_cpu_s = raw_step_rate(variants, cfg.raw_steps)
            rows.append({"round": k, "mode": "raw control steps (no env, no writing)", "kind": "raw",
                         "frames": cfg.raw_steps * len(variants), "rate": rate, "per_cpu_s": per_cpu_s})
            # Ordered by load: what keeps one core busy, then what keeps n cores busy. (A collection right
            # after a 2-process run came out ~15% slower here: the host seems to clock down under load.)
            for n in sorted({1, *counts}):
                if cfg.parallel_raw:
                    rows.append({"round": k, "mode": f"parallel raw, {n} process{'es' if n > 1 else ''}",
                                 "kind": "parallel", "processes": n, "frames": n * cfg.raw_steps * len(variants),
                                 "rate": parallel_raw_rate(variants, cfg.raw_steps, n)})
                for backend in cfg.backends.split(","):
                    for workers in counts:
                        if max(workers, 1) == n:
                            rows.append({"round": k, "kind": "collect", **_collect_row(cfg, root, backend, workers)})
    finally:
        if not cfg.out:
            shutil.rmtree(root, ignore_errors=True)
    return rows


def _collect_row(cfg: BenchConfig, root: Path, backend: str, workers: int) -> dict:
    from collect.runner import run as collect

    out = root / f"{backend}-workers{workers}.zarr"
    shutil.rmtree(out, ignore_errors=True)
    ray_start_s = None
    if backend == "ray":
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        ray_start_s = time.perf_counter() - t0
    try:
        t0, cpu0 = time.perf_counter(), _cpu_s()
        summary = collect(CollectConfig(out=str(out), variants=cfg.variants, episodes=cfg.episodes,
                                        steps=cfg.steps, workers=workers, backend=backend, progress=False))
        wall = time.perf_counter() - t0
        # collect.run returns while its workers exit; their CPU time counts once they are reaped.
        deadline = time.perf_counter() + 30
        while multiprocessing.active_children() and time.perf_counter() < deadline:
            time.sleep(0.01)
        parent_s, workers_s = (b - a for a, b in zip(cpu0, _cpu_s()))
    finally:
        if backend == "ray":
            ray.shutdown()
    now = summary["recorded_now"]
    first = now["first_commit"]
    sustained = (now["frames"] - first["frames"]) / max(now["seconds"] - first["seconds"], 1e-9)
    # Ray's workers are children of its raylet, not of this process: their CPU time is not in rusage.
    workers_s = workers_s if backend == "process" else None
    return {"mode": f"collect {backend}, workers={workers}", "backend": backend, "workers": workers,
            "episodes": now["episodes"], "frames": now["frames"], "seconds": wall, "rate": now["frames"] / wall,
            "sustained": sustained, "commits": now["commits"], "parent_cpu_s": parent_s,
            "per_cpu_s": now["frames"] / max(parent_s + workers_s, 1e-9) if workers_s is not None else None,
            "workers_cpu_s": workers_s, "ray_start_s": ray_start_s, "fingerprint": summary["fingerprint"]}


def _baseline(rows: list[dict]) -> float:
    """The raw rate to compare with: the faster of the loop in this process and in a fresh spawned
    process (what a worker is); on this machine the fresh process has been up to 30% faster."""
    return max(r["rate"] for r in rows if r["kind"] == "raw" or (r["kind"] == "parallel" and r["processes"] == 1))


def _fastest(rows: list[dict]) -> list[dict]:
    """One pseudo-round of each measurement's fastest round (the least disturbed, as `timeit` reads it):
    per mode its row of the highest rate, with the highest sustained rate over the rounds."""
    out = []
    for mode in dict.fromkeys(r["mode"] for r in rows):
        same = [r for r in rows if r["mode"] == mode]
        row = dict(max(same, key=lambda r: r["rate"]))
        if row.get("sustained") is not None:
            row["sustained"] = max(r["sustained"] for r in same)
        out.append(row)
    return out


def _process_row(mine: list[dict], workers: int) -> dict | None:
    """The process backend's collection row with `workers` among one round's rows."""
    return next((r for r in mine if r["kind"] == "collect" and r["backend"] == "process" and r["workers"] == workers),
                None)


def _round_ratios(mine: list[dict]) -> dict[str, float]:
    """Of one round: 1 worker's sustained and end-to-end rate over raw, each W's rate over 1 worker's,
    the parallel raw ceiling for W, and W's end-to-end speed-up over that ceiling."""
    out: dict[str, float] = {}
    raw = _baseline(mine)
    one = _process_row(mine, 1)
    par = {r["processes"]: r["rate"] for r in mine if r["kind"] == "parallel"}
    if one is None:
        return out
    out["1 worker sustained / raw"] = one["sustained"] / raw
    out["1 worker end to end / raw"] = one["rate"] / raw
    for r in mine:
        if r["kind"] == "collect" and r["backend"] == "process" and r["workers"] > 1:
            w = r["workers"]
            out[f"{w} workers / 1, end to end"] = r["rate"] / one["rate"]
            out[f"{w} workers / 1, sustained"] = r["sustained"] / one["sustained"]
            if w in par and 1 in par:
                out[f"parallel raw, {w} processes / 1"] = par[w] / par[1]
                out[f"{w} workers' end-to-end speed-up / the parallel raw one"] = (
                    r["rate"] / one["rate"] / (par[w] / par[1]))
    return out


def _ratios(rows: list[dict]) -> dict[str, list[float]]:
    """`_round_ratios` of every round, as lists over the rounds."""
    out: dict[str, list[float]] = {}
    for k in sorted({r["round"] for r in rows}):
        for name, value in _round_ratios([r for r in rows if r["round"] == k]).items():
            out.setdefault(name, []).append(value)
    return out


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) < 2:
        return values[0], values[0], values[0]
    q1, q2, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, q2, q3


def format_table(rows: list[dict]) -> str:
    paired = next((r for r in rows if r["kind"] == "paired"), None)
    rows = [r for r in rows if r["kind"] != "paired"]
    lines = ["| round | mode | frames | commits | wall s | CPU s parent + workers | frames per CPU s "
             "| frames/s end to end | frames/s sustained | sustained / raw (the faster raw row) "
             "| vs workers=1 (end to end, sustained) |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k in sorted({r["round"] for r in rows}):
        mine = [r for r in rows if r["round"] == k]
        raw = _baseline(mine)
        one = _process_row(mine, 1)
        par_one = next((r for r in mine if r["kind"] == "parallel" and r["processes"] == 1), None)
        for r in mine:
            if r["kind"] == "raw":
                lines.append(f"| {k} | {r['mode']} | {r['frames']} | | | | {r['per_cpu_s']:.0f} | {r['rate']:.0f} "
                             f"| {r['rate']:.0f} | {r['rate'] / raw:.2f} | |")
            elif r["kind"] == "parallel":
                vs = f"{r['rate'] / par_one['rate']:.2f}x" if par_one else ""
                own = f"{r['rate'] / raw:.2f}" if r["processes"] == 1 else ""
                lines.append(f"| {k} | {r['mode']} | {r['frames']} | | | | | {r['rate']:.0f} | | {own} | {vs} |")
            else:
                vs_one = f"{r['rate'] / one['rate']:.2f}x, {r['sustained'] / one['sustained']:.2f}x" if one else ""
                cpu = f"{r['parent_cpu_s']:.1f} + " + (f"{r['workers_cpu_s']:.1f}" if r["workers_cpu_s"] is not None
                                                       else "(Ray)")
                per_cpu = f"{r['per_cpu_s']:.0f}" if r["per_cpu_s"] is not None else ""
                lines.append(f"| {k} | {r['mode']} | {r['frames']} | {r['commits']} | {r['seconds']:.1f} | {cpu} "
                             f"| {per_cpu} | {r['rate']:.0f} | {r['sustained']:.0f} | {r['sustained'] / raw:.2f} "
                             f"| {vs_one} |")
        for r in mine:
            twin = _process_row(mine, r.get("workers"))
            if r.get("backend") == "ray" and twin is not None:
                per_episode_ms = (r["seconds"] - twin["seconds"]) / max(r["episodes"], 1) * 1e3
                lines.append(f"|  | Ray, workers={r['workers']}: start-up {r['ray_start_s']:.1f} s (not in the row), "
                             f"then {per_episode_ms:+.0f} ms per episode against the process backend "
                             f"({r['rate'] / twin['rate']:.2f}x its end-to-end rate) | | | | | | | | | |")
    ratios, best = _ratios(rows), _round_ratios(_fastest(rows))
    if ratios:
        lines += ["", f"Over {len({r['round'] for r in rows})} rounds: the median of the rounds' own ratios, each "
                  "round's ratio, and the ratio of each measurement's fastest round:", ""]
        for name, values in ratios.items():
            median = statistics.median(values)
            goal = ""
            if name == "1 worker sustained / raw" and paired is None:
                goal = f"; goal >= {GOAL_SINGLE:.2f}: {'met' if median >= GOAL_SINGLE else 'not met'}"
            elif name == "2 workers / 1, end to end":
                goal = f"; goal >= {GOAL_SPEEDUP:.1f}x: {'met' if median >= GOAL_SPEEDUP else 'not met'}"
            shown = ", ".join(f"{v:.2f}" for v in values)
            lines.append(f"- {name}: median {median:.2f} [{shown}], fastest rounds {best[name]:.2f}{goal}")
    if paired is not None:
        q1, q2, q3 = _quartiles(paired["ratios"])
        lines += ["", f"Recording rate / raw rate, {len(paired['ratios'])} paired episodes in one process (a "
                  "worker's whole job per episode against the bare loop on the same line): "
                  f"median {q2:.3f}, quartiles {q1:.3f}-{q3:.3f}, range {min(paired['ratios']):.3f}-"
                  f"{max(paired['ratios']):.3f}; goal >= {GOAL_SINGLE:.2f} (single-worker collection within 15% "
                  f"of the raw rate): {'met' if q2 >= GOAL_SINGLE else 'not met'}"]
    same = len({r["fingerprint"] for r in rows if r["kind"] == "collect"}) <= 1
    lines.append("")
    lines.append(f"identical datasets across backends, worker counts and rounds: {'yes' if same else 'NO'}; "
                 f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end (other work skews these)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    return run_command("linetracer-bench collect", BenchConfig, argv, _bench)


def _bench(cfg: BenchConfig) -> int:
    rows = run(cfg)
    print(format_table(rows))
    return 0 if len({r["fingerprint"] for r in rows if r["kind"] == "collect"}) <= 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
