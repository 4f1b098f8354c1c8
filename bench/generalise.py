"""`linetracer-bench generalise`: does a trained model predict well on kinds of line it was not trained on?

A suite of tracks, one of each kind the generalisation goals name (issue 13): a 1.5 cm and a 4 cm line,
a dashed line, 0.3 m hairpins, sinusoidal wiggles, a concave loop, and procedural-family seeds outside
the range the shipped model's data drew from. Each is driven by the controller (no exploration) with the
model running online through `linetracer-run`'s own code, and scored against copy-last-frame on the same
frames. The table per track: next-frame MSE (soft and binarised at 0.5) of the model and of copy-last,
their ratios, and whether the controller kept the line. Goals: soft ratio <= 0.5 and binarised ratio < 1
on every track.

The shapes are built here from their parameters, not read from files, and written as .json tracks into
--out so that anyone can drive or preview them (`linetracer-track FILE`). Results are also checked on
another suite of the same kinds that is not in the repository: nothing here is tuned to one track.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from collect import keys, open_dataset
from commandline import run_command
from live.cli import run as live_run
from live.config import LiveConfig
from robot import Line, Track

# Procedural-family seeds for the suite. A collection draws each episode's track seed from a SeedSequence
# (uniform uint32), so a dataset holds these small ones only by a 1-in-10^9 chance; `--data` checks it.
PROCEDURAL_SEEDS = (11, 12, 13)
GOAL_SOFT_RATIO = 0.5
_STEP_M = 0.01


def _polar_loop(radius_fn, n: int) -> np.ndarray:
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = radius_fn(theta)
    return np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)  # (n, 2)


def _resample(points: np.ndarray, step_m: float = _STEP_M) -> np.ndarray:
    """A closed polyline resampled at equal arc lengths of about `step_m`."""
    closed = np.vstack([points, points[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(s[-1] / step_m), 8)
    t = np.linspace(0, s[-1], n, endpoint=False)
    return np.stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])], axis=1)


def _stadium(length_m: float, radius_m: float) -> np.ndarray:
    """A closed stadium driven counter-clockwise: straights of `length_m`, half circles of `radius_m`."""
    half = length_m / 2
    bottom = np.stack([np.linspace(-half, half, 500, endpoint=False), np.full(500, -radius_m)], 1)
    a = np.linspace(-np.pi / 2, np.pi / 2, 600, endpoint=False)  # fine, so resampling leaves no kinks
    right = np.stack([half + radius_m * np.cos(a), radius_m * np.sin(a)], 1)
    top = np.stack([np.linspace(half, -half, 500, endpoint=False), np.full(500, radius_m)], 1)
    left = np.stack([-half + radius_m * np.cos(a + np.pi), radius_m * np.sin(a + np.pi)], 1)
    return _resample(np.vstack([bottom, right, top, left]))


def _track(name: str, points: np.ndarray, width_m: float, dash_m: tuple[float, float] | None = None) -> Track:
    heading = math.atan2(points[1, 1] - points[0, 1], points[1, 0] - points[0, 0])
    return Track(name=name, lines=(Line("main", points, closed=True, width_m=width_m, dash_m=dash_m),),
                 start_pose=(float(points[0, 0]), float(points[0, 1]), heading))


def suite_tracks() -> list[Track]:
    """The fixed tracks of the suite (the procedural seeds are added by `run`)."""
    ellipse = _resample(_polar_loop(lambda t: 1.1 / np.sqrt((np.cos(t) / 1.0) ** 2 + (np.sin(t) / 0.7) ** 2), 800))
    rounded = _resample(_polar_loop(lambda t: 1.0 * (1 + 0.12 * np.cos(3 * t + 0.5)), 800))
    wiggle_base = _stadium(2.4, 0.5)
    # Sinusoidal wiggles across the line, 4 cm amplitude, 0.9 m wavelength along it: 0.51 m turns on the
    # straights, 0.26 m where they ride the 0.5 m curves (the tightest turn of the suite).
    d = np.roll(wiggle_base, -1, axis=0) - np.roll(wiggle_base, 1, axis=0)  # periodic: a closed loop
    normal = np.stack([-d[:, 1], d[:, 0]], 1) / np.linalg.norm(d, axis=1, keepdims=True)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wiggle_base, axis=0), axis=1))])
    perimeter = s[-1] + float(np.linalg.norm(wiggle_base[0] - wiggle_base[-1]))  # the closing segment too
    wavelength = perimeter / round(perimeter / 0.9)  # a whole number of periods around the loop
    wiggle = wiggle_base + 0.04 * np.sin(2 * np.pi * s / wavelength)[:, None] * normal
    # A peanut: r = 1 + 0.3 cos 2t is concave at its waist.
    concave = _resample(_polar_loop(lambda t: 0.9 * (1 + 0.3 * np.cos(2 * t)), 1200))
    return [
        _track("thin_1.5cm", ellipse, 0.015),
        _track("wide_4cm", rounded, 0.04),
        _track("dashed_4on_3off", _resample(_polar_loop(lambda t: 1.0 * (1 + 0.1 * np.sin(2 * t)), 800)),
               0.025, (0.04, 0.03)),
        _track("hairpin_0.3m", _stadium(2.0, 0.3), 0.025),
        _track("wiggle", _resample(wiggle), 0.025),
        _track("concave", concave, 0.025),
    ]


@dataclass(frozen=True)
class GeneraliseConfig:
    """Drive a suite of unseen kinds of track with a model online and compare it with copy-last-frame."""

    checkpoint: Path | None = None
    """The model (RUN_DIR or checkpoint.pt); default: the shipped model."""
    out: Path = Path("runs/generalise")
    """Where the suite's .json tracks, each track's live metrics.json and the table (generalise.json, .md) go."""
    steps: int = 2000
    """Control steps per track (0.02 s each)."""
    seed: int = 0
    """Seed of the env reset and the controller."""
    procedural: bool = True
    """Also drive procedural-family tracks of seeds PROCEDURAL_SEEDS."""
    tracks: str = ""
    """Comma-separated .json tracks to drive instead of the built-in suite (another suite of these kinds)."""
    data: str = ""
    """The model's training dataset: refuse procedural seeds it holds (they would not be unseen)."""


def _row(name: str, metrics: dict) -> dict:
    model = metrics["model"]
    copy_last = model["copy_last_mse"]  # a binary guess: its soft and binarised errors are the same
    soft, binary = model["mse_soft"], model["mse_binary"]
    return {
        "track": name, "steps": metrics["steps"], "line_losses": metrics["line_losses"],
        "laps_driven": metrics["laps_driven"], "mse_soft": soft, "mse_binary": binary, "copy_last_mse": copy_last,
        "ratio_soft": soft / copy_last if copy_last else math.nan,
        "ratio_binary": binary / copy_last if copy_last else math.nan,
    }


def markdown(rows: list[dict], checkpoint: str) -> str:
    lines = [f"Model `{checkpoint}` online, controller without exploration.", "",
             "| track | steps | line losses | MSE | MSE binary | copy-last MSE | ratio | ratio binary | goal met |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        met = r["ratio_soft"] <= GOAL_SOFT_RATIO and r["ratio_binary"] < 1
        lines.append(f"| {r['track']} | {r['steps']} | {r['line_losses']} | {r['mse_soft']:.5f} | {r['mse_binary']:.5f} | "
                     f"{r['copy_last_mse']:.5f} | {r['ratio_soft']:.3f} | {r['ratio_binary']:.3f} | "
                     f"{'yes' if met else 'no'} |")
    worst = max(rows, key=lambda r: r["ratio_soft"])
    lines += ["", f"Worst soft ratio {worst['ratio_soft']:.3f} ({worst['track']}); goal <= {GOAL_SOFT_RATIO} on every "
              f"track: {'met' if all(r['ratio_soft'] <= GOAL_SOFT_RATIO and r['ratio_binary'] < 1 for r in rows) else 'not met'}."]
    return "\n".join(lines) + "\n"


def _check_unseen(data: str, seeds: tuple[int, ...]) -> None:
    dataset = open_dataset(data)
    seen = sorted(set(int(s) for s in dataset.meta[keys.TRACK_SEED]) & set(seeds))
    if seen:
        raise ValueError(f"{data} holds procedural track seeds {seen} of the suite: they are not unseen")


def run(cfg: GeneraliseConfig) -> list[dict]:
    if cfg.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {cfg.steps}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.tracks:
        entries = [(Path(p).stem, str(p), 0) for p in cfg.tracks.split(",") if p.strip()]
        for _, path, _ in entries:
            if not Path(path).is_file():
                raise ValueError(f"--tracks: {path}: no such file")
    else:
        entries = []
        for track in suite_tracks():
            path = out / f"{track.name}.json"
            path.write_text(json.dumps(track.to_dict()))
            entries.append((track.name, str(path), 0))
        if cfg.procedural:
            if cfg.data:
                _check_unseen(cfg.data, PROCEDURAL_SEEDS)
            entries += [(f"procedural_seed{seed}", "procedural", seed) for seed in PROCEDURAL_SEEDS]
    rows = []
    base = LiveConfig(out=out, checkpoint=cfg.checkpoint, steps=cfg.steps, seed=cfg.seed, rerun="none",
                      progress=False, representation_every=0)
    for name, track, track_seed in entries:
        t0 = time.perf_counter()
        metrics = live_run(replace(base, out=out / name, track=track, track_seed=track_seed))
        rows.append({**_row(name, metrics), "seconds": round(time.perf_counter() - t0, 2)})
    checkpoint = str(cfg.checkpoint) if cfg.checkpoint else "assets/model/checkpoint.pt (shipped)"
    (out / "generalise.json").write_text(json.dumps({"checkpoint": checkpoint, "rows": rows}, indent=1))
    (out / "generalise.md").write_text(markdown(rows, checkpoint))
    return rows


def main(argv: list[str] | None = None) -> int:
    def body(cfg: GeneraliseConfig) -> int:
        print(markdown(run(cfg), str(cfg.checkpoint or "shipped")), end="")
        return 0

    return run_command("linetracer-bench generalise", GeneraliseConfig, argv, body)
