"""Section 8 of the report: does the model's open-loop rollout make up for a delayed camera?

Every track of the budget x sensor delay K x {delayed, compensated} (and K = 0, undelayed): the controller
(without exploration noise) drives one lap (at most `delay_max_steps` steps) seeing the observation of K
steps ago, either as it is (delayed) or replaced by MT-AFA-PredNet's K-step open-loop prediction of the
current frame (compensated). Measured: mean cross-track error and line losses per lap, and the fraction of
the delay's cost that compensation recovers, (delayed - compensated) / (delayed - undelayed).

Each drive is one `linetracer-run` (`live.run`, the command's own code) in a spawned process, `cfg.workers` at
a time (each drive is one core's work: the simulator and the model at batch 1). Results are cached in
DIR/delay.json, keyed by the checkpoint's step and the budget, so a second report reuses them.
"""

from __future__ import annotations

import json
import logging
import math
import statistics
import multiprocessing
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from live import LiveConfig
from live import run as run_live

from report.config import ReportConfig
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from train.checkpoint import CHECKPOINT_NAME, load_checkpoint

log = logging.getLogger(__name__)

CACHE_NAME = "delay.json"
GOAL_RECOVERED = 0.5
# A delay "costs" tracking only past these (below them the recovered fraction is noise over noise).
COST_FLOOR = {"cross_cm": 0.01, "losses": 0.05}
MODES = ("undelayed", "delayed", "compensated")


def _drive(checkpoint: Path, track: str, k: int, mode: str, laps: int, max_steps: int, feed: str) -> dict:
    """One `linetracer-run` drive; the row of the tables."""
    with tempfile.TemporaryDirectory(prefix="linetracer-report-delay-") as tmp:
        m = run_live(LiveConfig(out=Path(tmp), checkpoint=Path(checkpoint), track=track, steps=max_steps, laps=laps,
                                sensor_delay=k, compensate=mode == "compensated", rollout_feed=feed, rerun="none",
                                representation_every=0, progress=False))
    delayed_mse = m["delayed_frame_vs_current"]["mse_binary"] if k else 0.0
    # Binarised, as the policy sees it, in the same run as the delayed frame's column.
    policy_mse = m["compensated_vs_current"]["mse_binary"] if mode == "compensated" else delayed_mse
    return {"track": track, "k": k, "mode": mode, "cross_cm": m["cross_track_mean_m"] * 100,
            "losses": m["line_losses_per_lap"], "laps": m["laps_driven"], "terminated": bool(m["terminated"]),
            "delayed_mse": delayed_mse, "policy_mse": policy_mse}


def run_delays(cfg: ReportConfig, runs: dict[str, Path]) -> tuple[dict, bool]:
    """Every drive of the budget with the first seed's MT-AFA-PredNet, cached; (results, whether this call
    drove anything)."""
    budget = cfg.budget
    name = f"mtafa-table1-s{cfg.seeds[0]}"
    checkpoint = runs[name]
    setup = {"run": name, "step": int(load_checkpoint(Path(checkpoint) / CHECKPOINT_NAME)["step"]),
             "tracks": list(budget.delay_tracks), "delays": sorted({0, *budget.delays}), "laps": budget.delay_laps,
             "max_steps": budget.delay_max_steps, "rollout_feed": "binary"}
    cache_path = Path(cfg.out) / CACHE_NAME
    if cache_path.exists():
        cached = json.loads(cache_path.read_text())
        if cached.get("setup") == setup:
            return cached, False
    jobs = [(track, k, mode) for track in setup["tracks"] for k in setup["delays"]
            for mode in (("undelayed",) if k == 0 else ("delayed", "compensated"))]
    log.info("delay: %d drives of %s, %d at a time", len(jobs), name, cfg.workers)
    # Spawned, not forked: a forked child would inherit this process's torch thread pool and PyBullet state.
    with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_drive, checkpoint, *job, setup["laps"], setup["max_steps"], setup["rollout_feed"])
                   for job in jobs]
        rows = [future.result() for future in futures]
    result = {"setup": setup, "rows": rows}
    cache_path.write_text(json.dumps(result, indent=1))
    return result, True


def recovered_fractions(result: dict) -> dict[int, dict[str, list[float]]]:
    """{K: {measure: [fraction per track]}} for every K >= 1; NaN where the delay costs less than the floor."""
    table = {(r["track"], r["k"], r["mode"]): r for r in result["rows"]}
    out = {}
    for k in result["setup"]["delays"]:
        if k == 0:
            continue
        cells: dict[str, list[float]] = {key: [] for key in COST_FLOOR}
        for track in result["setup"]["tracks"]:
            base, delayed, comp = (table[(track, 0, "undelayed")], table[(track, k, "delayed")],
                                   table[(track, k, "compensated")])
            for key, floor in COST_FLOOR.items():
                cost = delayed[key] - base[key]
                cells[key].append((delayed[key] - comp[key]) / cost if cost >= floor else math.nan)
        out[k] = cells
    return out


def _fmt(values: list[float]) -> str:
    return ", ".join("n/a" if math.isnan(v) else f"{v:.2f}" for v in values)


def _mean(values: list[float]) -> str:
    finite = [v for v in values if not math.isnan(v)]
    return f"{statistics.fmean(finite):.2f}" if finite else "n/a"


def delay_compensation(ctx: Context) -> Claim:
    result = ctx.delay
    setup = result["setup"]
    claim = Claim(8, "Delay compensation", "not in the paper: the project's own experiment (formerly "
                  "`linetracer-bench live delay`). With the camera K steps late, the controller steering from "
                  f"the model's K-step open-loop prediction recovers at least {GOAL_RECOVERED:.0%} of the "
                  "tracking quality the delay costs.")
    length = (f"{setup['laps']} lap(s) per drive (at most {setup['max_steps']} steps)" if setup["laps"] else
              f"{setup['max_steps']} steps per drive")
    claim.body += [f"{setup['run']} (step {setup['step']}) online; {length}, controller without exploration noise, "
                   "rollouts fed binarised predictions.", "",
                   "| track | K | mode | cross-track mean cm | line losses per lap | laps driven | ended early | "
                   "delayed-frame MSE vs current | policy-frame MSE vs current |",
                   "|---|---:|---|---:|---:|---:|---|---:|---:|"]
    for r in result["rows"]:
        claim.body.append(f"| {r['track']} | {r['k']} | {r['mode']} | {r['cross_cm']:.3f} | {r['losses']:.2f} | "
                          f"{r['laps']:.2f} | {'yes' if r['terminated'] else 'no'} | {r['delayed_mse']:.4f} | "
                          f"{r['policy_mse']:.4f} |")
    claim.body += ["", "Recovered fraction of the delay's cost, (delayed - compensated) / (delayed - undelayed); "
                   f"n/a where the delay costs < {COST_FLOOR['cross_cm']} cm or < {COST_FLOOR['losses']} losses "
                   "per lap:", "", "| K | cross-track, per track | mean | line losses/lap, per track | mean |",
                   "|---:|---|---:|---|---:|"]
    fractions = recovered_fractions(result)
    for k, cells in fractions.items():
        claim.body.append(f"| {k} | {_fmt(cells['cross_cm'])} | {_mean(cells['cross_cm'])} | "
                          f"{_fmt(cells['losses'])} | {_mean(cells['losses'])} |")
    recovered = [v for cells in fractions.values() for values in cells.values() for v in values if not math.isnan(v)]
    if not recovered:
        verdict, evidence = OPEN, "no delay cost anything to recover"
    else:
        mean = statistics.fmean(recovered)
        verdict = HOLDS if mean >= GOAL_RECOVERED else FAILS
        evidence = (f"recovered fraction mean {mean:.2f}, lowest {min(recovered):.2f} over every (track, K, "
                    "measure) where the delay costs")
        claim.numbers = {"recovered_mean": mean, "recovered_min": min(recovered)}
    claim.verdicts.append((f"compensation recovers >= {GOAL_RECOVERED:.0%} of the delay's cost", verdict, evidence))
    return claim
