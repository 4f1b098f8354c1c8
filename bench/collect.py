"""`linetracer-bench collect`: dataset collection throughput (frames/s) for 1 and 2 workers, against the
raw control-step rate measured in the same run (`Simulator.step` + `observe` + `LineFollower.act`:
no env, no writing).

    linetracer-bench collect --episodes 8 --steps 1000

"End to end" is frames over the whole `collect.run` (spawning workers, building tracks, writing,
the final summary); "sustained" leaves out the time to the first commit, i.e. the setup.
Goals: sustained single-worker rate within 15% of the raw rate; 2 workers >= 1.8x one worker.
`--backends process,ray` adds the Ray backend's rows and its overhead per episode against the process
backend with the same workers.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from collect.config import DEFAULT_VARIANTS, CollectConfig, controller_config
from collect.parsing import parse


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
    """Control steps per variant for the raw rate."""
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


def raw_step_rate(variants: Sequence[str], steps: int) -> tuple[float, float]:
    """Control steps per second (wall, and CPU) of the bare loop observe -> act -> step, over `variants`."""
    from robot import LineFollower, Simulator, make_track

    total_s = cpu_s = 0.0
    for name in variants:
        with Simulator(make_track(name, seed=0)) as sim:
            follower = LineFollower(controller_config(True), sim.config.car, sim.config.camera, seed=0)
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(steps):
                obs = sim.observe()
                sim.step(follower.act(obs.image, obs.line_sensors))
            total_s += time.perf_counter() - t0
            cpu_s += time.process_time() - c0
    return steps * len(variants) / total_s, steps * len(variants) / cpu_s


def _cpu_s() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its finished children."""
    me, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, children.ru_utime + children.ru_stime


def run(cfg: BenchConfig) -> list[dict]:
    variants = cfg.variants.split(",")
    rate, per_cpu_s = raw_step_rate(variants, cfg.raw_steps)
    rows = [{"mode": "raw control steps (no env, no writing)", "frames": cfg.raw_steps * len(variants),
             "rate": rate, "per_cpu_s": per_cpu_s}]
    root = Path(cfg.out) if cfg.out else Path(tempfile.mkdtemp(prefix="linetracer-bench-collect-"))
    try:
        for backend in cfg.backends.split(","):
            for workers in (int(w) for w in cfg.workers.split(",")):
                rows.append(_collect_row(cfg, root, backend, workers))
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


def format_table(rows: list[dict]) -> str:
    raw = rows[0]["rate"]
    one = next((r for r in rows if r.get("workers") == 1 and r.get("backend") == "process"), None)
    lines = ["| mode | frames | commits | wall s | CPU s parent + workers | frames per CPU s | frames/s end to end "
             "| frames/s sustained | sustained / raw | vs workers=1 (end to end, sustained) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
             f"| {rows[0]['mode']} | {rows[0]['frames']} | | | | {rows[0]['per_cpu_s']:.0f} | {raw:.0f} | {raw:.0f} "
             "| 1.00 | |"]
    for r in rows[1:]:
        vs_one = f"{r['rate'] / one['rate']:.2f}x, {r['sustained'] / one['sustained']:.2f}x" if one else ""
        cpu = f"{r['parent_cpu_s']:.1f} + " + (f"{r['workers_cpu_s']:.1f}" if r["workers_cpu_s"] is not None else "(Ray)")
        per_cpu = f"{r['per_cpu_s']:.0f}" if r["per_cpu_s"] is not None else ""
        lines.append(f"| {r['mode']} | {r['frames']} | {r['commits']} | {r['seconds']:.1f} | {cpu} | {per_cpu} "
                     f"| {r['rate']:.0f} | {r['sustained']:.0f} | {r['sustained'] / raw:.2f} | {vs_one} |")
    for r in rows[1:]:
        twin = next((p for p in rows[1:] if p.get("backend") == "process" and p["workers"] == r["workers"]), None)
        if r.get("backend") == "ray" and twin is not None:
            per_episode_ms = (r["seconds"] - twin["seconds"]) / max(r["episodes"], 1) * 1e3
            lines.append("")
            lines.append(f"Ray, workers={r['workers']}: start-up {r['ray_start_s']:.1f} s (not in the row), then "
                         f"{per_episode_ms:+.0f} ms per episode against the process backend "
                         f"({r['rate'] / twin['rate']:.2f}x its end-to-end rate)")
    same = len({r["fingerprint"] for r in rows[1:]}) <= 1
    lines.append("")
    lines.append(f"identical datasets across backends and worker counts: {'yes' if same else 'NO'}; "
                 f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end (other work skews these)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    cfg = parse(BenchConfig, argv, "linetracer-bench collect")
    rows = run(cfg)
    print(format_table(rows))
    return 0 if len({r["fingerprint"] for r in rows[1:]}) <= 1 else 1


if __name__ == "__main__":
    raise SystemExit(main())
