"""`linetracer-demo`: the whole pipeline on embedded defaults, in a few minutes on 2 CPU cores.

1. collect a small dataset over base, its three variants and the junction track;
2. train MT-AFA-PredNet (the paper's direct head, and the residual head for comparison) and the baselines
   (PredNet without action, LSTM, LSTM with action) briefly, side by side (one process per core);
3. evaluate them on the held-out episodes against copy-last-frame (short rollouts: `train.pipeline`);
4. run the closed loop on the junction track with MT-AFA-PredNet predicting online;
then print the table, the stage times and where the Rerun files are. Steps 1-3 are `train.pipeline`'s,
which linetracer-report shares; every step is the project's own command code, so what the demo does a
user can do step by step (the commands are printed).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path


from collect.config import CollectConfig
from commandline import command_line, run_command
from live.cli import run as run_live
from live.config import LiveConfig
from train.config import TrainConfig
from train.evaluate import EvalConfig, markdown_table
from train.evaluate import run as evaluate
from train.pipeline import QUICK_HORIZON, QUICK_ROLLOUT_EVERY, collect_dataset, side_by_side, train_all

PROG = "linetracer-demo"
RUN_ONLY = ("progress",)  # fields of the printed commands that change how a step shows, not what it computes
DEMO_VARIANTS = "base,variant1,variant2,variant3,junction"
# (run directory, --model, --head): what the demo trains, MT-AFA-PredNet first.
DEMO_RUNS = (
    ("mtafa", "mtafa", ""),
    ("mtafa_residual", "mtafa", "residual"),
    ("prednet", "prednet", ""),
    ("lstm", "lstm", ""),
    ("lstm_action", "lstm_action", ""),
)


@dataclass(frozen=True)
class DemoConfig:
    """Collect, train, evaluate and drive with the model online, on small embedded defaults."""

    out: Path = Path("runs/demo")
    """Everything lands here: data.zarr, one run directory per model, eval.json/.md, live/."""
    episodes: int = 4
    """Episodes per variant (five variants)."""
    steps: int = 750
    """Control steps per episode (15 s)."""
    train_steps: int = 1000
    """Optimizer steps per model (a third of linetracer-train's default: the demo must stay short)."""
    live_steps: int = 1500
    """Closed-loop steps on the junction track (30 s of driving)."""
    seed: int = 0
    """Seed of everything."""
    workers: int = 2
    """Collection worker processes."""
    progress: bool = True
    """Progress bars."""

    def __post_init__(self) -> None:
        for name in ("episodes", "steps", "train_steps", "live_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.episodes < 2:
            raise ValueError(f"--episodes must be >= 2 so that every variant has a held-out episode, got {self.episodes}")


def run(cfg: DemoConfig) -> dict:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data.zarr"
    timings: dict[str, float] = {}
    commands: list[str] = []

    t0 = time.perf_counter()
    collect_cfg = CollectConfig(out=str(data), variants=DEMO_VARIANTS, episodes=cfg.episodes, steps=cfg.steps,
                                seed=cfg.seed, workers=cfg.workers, progress=cfg.progress)
    collect_dataset(collect_cfg)
    commands.append(command_line("linetracer-collect", collect_cfg, skip=RUN_ONLY))
    timings["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    runs = {name: out / name for name, _, _ in DEMO_RUNS}
    train_cfgs = [TrainConfig(data=str(data), out=runs[name], steps=cfg.train_steps, seed=cfg.seed, model=model,
                              head=head, progress=cfg.progress) for name, model, head in DEMO_RUNS]
    trained = train_all(train_cfgs, progress=cfg.progress)
    # resume and threads: how train_all runs them side by side, not what they compute
    commands += [command_line("linetracer-train", c, skip=(*RUN_ONLY, "resume", "threads")) for c in train_cfgs]
    timings["train_s"] = time.perf_counter() - t0
    processes, threads = side_by_side(len(train_cfgs))

    t0 = time.perf_counter()
    eval_out = out / "eval.json"
    eval_cfg = EvalConfig(checkpoint=runs["mtafa"], data=str(data), out=eval_out,
                          baselines=tuple(runs[n] for n, _, _ in DEMO_RUNS[1:]), horizon=QUICK_HORIZON,
                          rollout_every=QUICK_ROLLOUT_EVERY)
    report = evaluate(eval_cfg)
    commands.append(command_line("linetracer-eval", eval_cfg))
    timings["eval_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    live_dir = out / "live"
    live_cfg = LiveConfig(out=live_dir, checkpoint=runs["mtafa"], track="junction", steps=cfg.live_steps,
                          seed=cfg.seed, baselines=(runs["prednet"],), progress=cfg.progress)
    live = run_live(live_cfg)
    commands.append(command_line("linetracer-run", live_cfg, skip=RUN_ONLY))
    timings["live_s"] = time.perf_counter() - t0

    summary = {"eval": str(eval_out), "live": live, "timings_s": {k: round(v, 1) for k, v in timings.items()},
               # Each run's own training time (they overlap: train_s is the stage's wall time).
               "train_runs_s": {p.name: round(r.seconds, 1) for p, r in trained.items()},
               "train_side_by_side": {"processes": processes, "threads_each": threads},
               "commands": commands, "report": report,
               "rerun_files": [str(runs[n] / "train.rrd") for n, _, _ in DEMO_RUNS] + [str(live_dir / "live.rrd")]}
    (out / "demo.json").write_text(json.dumps({k: v for k, v in summary.items() if k != "report"}, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    return run_command(PROG, DemoConfig, argv, _demo)


def _demo(cfg: DemoConfig) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    t0 = time.perf_counter()
    summary = run(cfg)
    print()
    print(markdown_table(summary["report"]), end="")
    live = summary["live"]
    m = live["model"]
    print(f"\nclosed loop on junction: {live['steps']} steps, {live['laps']} laps, online next-frame MSE "
          f"{m['mse_soft']:.5f} vs copy-last {m['copy_last_mse']:.5f}, model step median "
          f"{live['model_latency_ms']['median_ms']:.3f} ms")
    print("\nRerun recordings (open with `rerun FILE`):")
    for path in summary["rerun_files"]:
        print(f"  rerun {path}")
    print("\nthe same, step by step:")
    for command in summary["commands"]:
        print(f"  {command}")
    stages = ", ".join(f"{k.removesuffix('_s')} {v:.0f} s" for k, v in summary["timings_s"].items())
    print(f"\nstages: {stages} (training {summary['train_side_by_side']['processes']} runs at a time)")
    print(f"done in {time.perf_counter() - t0:.0f} s; timings in {Path(cfg.out) / 'demo.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
