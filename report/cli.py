"""`linetracer-report`: regenerate the report on the paper's line-tracer findings, from a fixed seed.

    linetracer-report --out DIR [--mode quick|full]

collects the dataset, trains MT-AFA-PredNet and the baselines over several seeds, evaluates them, runs the
analyses of `report/claims.py` and the delay-compensation drives of `report/delay.py`, and writes
DIR/report.md with DIR/figures/*.png. Finished stages are
reused when the command runs again on the same DIR.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import time
from pathlib import Path

import torch

from collect import open_dataset
from commandline import run_command
from report import claims as claims_module
from report import cue_stage
from report import delay as delay_module
from report.context import Context
from report.history import RULE_CHANGES, changed_verdicts
from report.config import ReportConfig
from report.pipeline import collect_data, evaluate_runs, run_specs, train_models
from train.checkpoint import package_versions

PROG = "linetracer-report"
REPORT_NAME = "report.md"
STAGES_NAME = "stage_timings.json"


def run(cfg: ReportConfig) -> dict:
    """Build the report; returns {"report": path, "claims": [...], "timings_s": {...}}."""
    torch.set_num_threads(1)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # The data, model and evaluation stages are skipped when their output is there: their time is kept
    # from the invocation that did the work, so the report states what regenerating it costs.
    stages_path = out / STAGES_NAME
    stages = json.loads(stages_path.read_text()) if stages_path.exists() else {}
    invocation_t0 = time.perf_counter()

    def stage(name: str, work):
        t0 = time.perf_counter()
        value, did_work = work()
        if did_work or name not in stages:
            stages[name] = stages.get(name, 0.0) * did_work + time.perf_counter() - t0  # resumed: adds up
            stages_path.write_text(json.dumps(stages, indent=1))
        return value

    data = stage("collect", lambda: collect_data(cfg))
    runs = stage("train", lambda: train_models(cfg, data))
    dataset = open_dataset(data)
    evaluation = stage("evaluate", lambda: evaluate_runs(cfg, dataset, runs))
    delay = stage("delay", lambda: delay_module.run_delays(cfg, runs))
    cue_data = stage("cue collect", lambda: cue_stage.collect_cue(cfg))
    cue_runs = stage("cue train", lambda: cue_stage.train_cue(cfg, cue_data, runs))
    cue = stage("cue measure", lambda: cue_stage.measure_cue(cfg, cue_data, cue_runs))
    timings: dict[str, float] = dict(stages)
    ctx = Context(cfg, dataset, runs, evaluation, out / "figures", delay=delay, cue=cue)
    results = []
    for make in (*claims_module.CLAIMS, delay_module.delay_compensation):
        t0 = time.perf_counter()
        results.append(make(ctx))
        timings[f"claim {results[-1].number}"] = time.perf_counter() - t0
    ctx.forget_traces()
    text = render(cfg, dataset, results, timings, time.perf_counter() - invocation_t0)
    (out / REPORT_NAME).write_text(text)
    summary = {"report": str(out / REPORT_NAME), "timings_s": {k: round(v, 1) for k, v in timings.items()},
               "claims": [{"number": c.number, "title": c.title, "numbers": c.numbers,
                           "verdicts": [{"statement": s, "verdict": v, "evidence": e} for s, v, e in c.verdicts]}
                          for c in results],
               # the statements whose rule changed since the previous committed report (report/history.py)
               "rule_changes": sorted(RULE_CHANGES)}
    (out / "report.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def render(cfg: ReportConfig, dataset, results: list, timings: dict[str, float], invocation_s: float) -> str:
    budget = cfg.budget
    total = sum(timings.values())
    versions = package_versions()
    lines = [
        "# MT-AFA-PredNet on the line tracer: the paper's findings, measured",
        "",
        f"Regenerate with `linetracer-report --out {cfg.out} --mode {cfg.mode}` (every number and figure below "
        f"comes from that command; seeds {list(cfg.seeds)}, data seed {cfg.data_seed}).",
        "",
        f"- **Data**: {dataset.num_episodes} episodes ({budget.episodes} per track of {', '.join(dataset.variants)}), "
        f"{budget.steps} steps each (0.02 s), {dataset.num_frames} frames; fingerprint `{dataset.fingerprint()[:16]}`.",
        f"- **Models**: {len(run_specs(cfg))} training runs of {budget.train_steps} steps, batch {budget.batch}, "
        f"window {budget.window} (linetracer-train defaults otherwise); each scored on its own held-out "
        "episodes (one in five per track, drawn with its seed) against copy-last-frame on the same episodes.",
        f"- **Runtime** from an empty directory: {total / 60:.1f} min on {platform.machine()} with "
        f"{os.cpu_count()} CPUs and {cfg.workers} training processes ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        + f"); this invocation, reusing what was there: {invocation_s / 60:.1f} min.",
        "- **Versions**: " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items())) + ".",
        "- **Verdicts** follow rules fixed in code before the numbers, each able to give \"does not hold\": a "
        "comparison over seeds (`report/context.py`) holds when every seed goes the claimed way (a ratio by at "
        "least 1%), does not hold when the mean goes the other way, and is inconclusive in between; the rules "
        "of claims 2, 3, 5 and 7 are in the docstrings of `report/layers.py`, `report/variants.py`, "
        "`report/attention.py`, `report/cue.py` (7a-7c) and `report/retention.py` (7d). A claim read off a dead layer is inconclusive.",
        "- **Networks**: MT-AFA-PredNet with Table 1's preset (3 layers, tau 1.0/1.1/1.3) unless a claim says "
        "otherwise; section 4.2's 2-layer network is the `two_layer` preset (tau 1.0/1.3). Each claim names "
        "the ones it reads.",
        "",
    ]
    if cfg.mode == "quick":
        lines += ["> **Quick mode**: a smoke run of the pipeline on a tiny budget. Its numbers say nothing about "
                  "the paper; run `--mode full` for the report.", ""]
    lines += ["## Summary", "", "| # | claim | verdict | evidence |", "|---|---|---|---|"]
    for c in results:
        for statement, verdict, evidence in c.verdicts:
            lines.append(f"| {c.number} | {statement} | **{verdict}** | {evidence} |")
    lines += ["", f"**Changed since the previous report** (`{cfg.previous}`):", ""]
    lines += changed_verdicts(cfg.previous, results)
    lines.append("")
    for c in results:
        lines += [f"## {c.number}. {c.title}", "", f"*Paper*: {c.paper}", ""]
        if c.uses:
            lines += [f"*Networks*: {c.uses}.", ""]
        for statement, verdict, evidence in c.verdicts:
            lines.append(f"- {statement}: **{verdict}** ({evidence})")
        lines.append("")
        lines += c.body
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    return run_command(PROG, ReportConfig, argv, _report)


def _report(cfg: ReportConfig) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    summary = run(cfg)
    for c in summary["claims"]:
        for v in c["verdicts"]:
            print(f"{c['number']}. {v['statement']}: {v['verdict']} ({v['evidence']})")
    print(f"wrote {summary['report']} ({sum(summary['timings_s'].values()) / 60:.1f} min of work in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
