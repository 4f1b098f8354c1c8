"""The cue-delay experiment's data, networks and measurements (issue 19), and claim 7 built from them.

Stages, each skipped when its output is in the report directory (like report/pipeline.py's):
- `collect_cue`: cue-delay drives (robot/cue.py) with their twins: `cue_train.zarr` (every delay),
  `cue_short.zarr` (delays 10 and 25 only, for the learned-tau control 7c) and `cue_test.zarr`, held out (another
  data seed), where every network is scored;
- `train_cue`: every `report.cue.CUE_RUNS` network at every seed, warm-started from the report's run of the same
  model and seed (`CueRun.source_preset`) and trained on cue drives in chunks of `Budget.cue_window` frames;
- `measure_cue`: each network's gain per delay on the held-out twins, its layers' shares and its taus
  (`report.cue.measure`), cached in DIR/cue.json by checkpoint step.
`cue_delay` builds claim 7 from them by the rules of report/cue.py, and appends the old design (the variant
probe after the variant region, report/retention.py) as 7d.
"""

from __future__ import annotations

import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from collect import open_dataset
from collect.config import CollectConfig
from report import figures
from report.config import DT_S, MODEL_HEADS, ReportConfig
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from report.cue import (CUE_RUNS, LONG_DELAY, MARGIN, SHORT_DELAYS, CueRun, layer_verdict, learned_tau_verdict,
                        long_delay_difference, measure, power_control, summaries_of, title_verdict)
from report.memory import episodes_for_power, twin_episodes
from robot.cue import CueDelayConfig
from train.checkpoint import load_checkpoint, load_model
from train.config import TrainConfig
from train.pipeline import collect_dataset, train_all

CUE_DATA = {"train": "cue_train.zarr", "short": "cue_short.zarr", "test": "cue_test.zarr"}
CUE_RESULTS = "cue.json"
CUE_RECORDING = "cue_twin.rrd"
"""A twin pair through the slow-tau network of the first seed (viz/twin_view.py)."""
CUE_TEST_SEED_OFFSET = 1000
"""The held-out cue drives' data seed: the report's data seed plus this (other tracks, other drives)."""
CUE_SHORT_SEED_OFFSET = 2000


def collect_cue(cfg: ReportConfig) -> tuple[dict[str, Path], bool]:
    """The three cue stores ({part: path}) and whether this call recorded anything."""
    budget, out = cfg.budget, Path(cfg.out)
    parts = {
        "train": (budget.cue_episodes, cfg.data_seed, CueDelayConfig()),
        "short": (budget.cue_episodes, cfg.data_seed + CUE_SHORT_SEED_OFFSET, CueDelayConfig(delays_steps=SHORT_DELAYS)),
        "test": (budget.cue_test_episodes, cfg.data_seed + CUE_TEST_SEED_OFFSET, CueDelayConfig()),
    }
    paths, did = {}, False
    for part, (episodes, seed, cue) in parts.items():
        path, recorded = collect_dataset(CollectConfig(out=str(out / CUE_DATA[part]), variants="cue_delay",
                                                       episodes=episodes, steps=budget.cue_steps, seed=seed, cue=cue,
                                                       # a drive or two: in this process (starting
                                                       # workers would cost more than they save)
                                                       workers=0 if episodes <= 2 else min(cfg.workers, 2),
                                                       progress=cfg.progress))
        paths[part], did = Path(path), did or recorded
    return paths, did


def cue_runs(cfg: ReportConfig) -> list[tuple[CueRun, int]]:
    wanted = cfg.budget.cue_networks
    return [(run, seed) for seed in cfg.seeds for run in CUE_RUNS if not wanted or run.name(seed).rsplit("-s", 1)[0] in wanted]


def _train_config(cfg: ReportConfig, run: CueRun, seed: int, data: dict[str, Path], runs: dict[str, Path]) -> TrainConfig:
    budget = cfg.budget
    source = runs.get(f"{run.model}-{run.source_preset}-s{seed}")
    return TrainConfig(data=data["short" if run.short else "train"], out=Path(cfg.out) / "runs" / run.name(seed),
                       steps=budget.cue_train_steps, seed=seed, model=run.model, preset=run.preset,
                       head=MODEL_HEADS.get(run.model, ""), batch=budget.cue_batch, window=budget.cue_window,
                       lr=budget.cue_lr, onset_weight=budget.cue_onset_weight, log_every=0,
                       # two validations of a real run, one at the end of a smoke run's few steps
                       eval_every=budget.cue_train_steps // 2 if budget.cue_train_steps >= 100 else budget.cue_train_steps, rerun="none",
                       init_from=str(source / "checkpoint.pt") if source is not None else "", threads=1,
                       progress=False)


def train_cue(cfg: ReportConfig, data: dict[str, Path], runs: dict[str, Path]) -> tuple[dict[str, Path], bool]:
    """Train the cue networks not trained yet ({run name: run dir}, whether this call trained any)."""
    configs = {run.name(seed): _train_config(cfg, run, seed, data, runs) for run, seed in cue_runs(cfg)}
    # A few steps each (the quick budget): in this process, where a spawned trainer's start-up would cost more.
    processes = 1 if cfg.budget.cue_train_steps <= 10 else cfg.workers
    trained = train_all(list(configs.values()), processes=processes, progress=False)
    return {name: Path(c.out) for name, c in configs.items()}, bool(trained)


def measure_cue(cfg: ReportConfig, data: dict[str, Path], cue: dict[str, Path]) -> tuple[dict, bool]:
    """{run name: `report.cue.measure` entry + its step and history} on the held-out twins, cached in
    DIR/cue.json by checkpoint step, `cfg.workers` networks side by side (spawned processes of one torch thread;
    in this process for the quick budget's few drives); and whether this call measured anything."""
    path = Path(cfg.out) / CUE_RESULTS
    test = open_dataset(data["test"])
    cache = json.loads(path.read_text()) if path.exists() else {}
    if cache.get("fingerprint") != test.fingerprint():
        cache = {"fingerprint": test.fingerprint(), "runs": {}}
    todo = {name: run_dir for name, run_dir in cue.items()
            if cache["runs"].get(name, {}).get("step") != load_checkpoint(run_dir / "checkpoint.pt")["step"]}

    def store(name: str, entry: dict) -> None:
        cache["runs"][name] = entry
        path.write_text(json.dumps(cache, indent=1, default=float))

    key = (str(data["test"]), cache["fingerprint"])
    if cfg.workers == 1 or len(todo) <= 1 or cfg.budget.cue_test_episodes <= 2:
        for name, run_dir in todo.items():
            store(name, _measure_run(key, run_dir, "-short-" not in name))
        _TWINS.clear()  # this process goes on to the claims
    else:
        with ProcessPoolExecutor(min(cfg.workers, len(todo)), mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_measure_run, key, run_dir, "-short-" not in name): name
                       for name, run_dir in todo.items()}
            for future in as_completed(futures):
                store(futures[future], future.result())
    did = bool(todo)
    recording = Path(cfg.out) / CUE_RECORDING
    shown = _find("slow").name(cfg.seeds[0])
    if (did or not recording.exists()) and shown in cue:
        record_twin_pair(recording, cue[shown] / "checkpoint.pt", test)
    return cache, did


_TWINS: dict[tuple[str, str], object] = {}
"""A measuring process's held-out twins by (store path, fingerprint): read once per process and store."""


def _measure_run(key: tuple[str, str], run_dir: Path, shares: bool) -> dict:
    """One network's entry of DIR/cue.json (a spawned worker's whole job); `key` the held-out store's (path,
    fingerprint)."""
    import torch

    torch.set_num_threads(1)
    if key not in _TWINS:
        _TWINS.clear()  # one store at a time
        _TWINS[key] = twin_episodes(open_dataset(key[0]))
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    model, _ = load_model(run_dir / "checkpoint.pt")
    entry = measure(model, _TWINS[key], shares=shares)
    entry["step"] = ckpt["step"]
    entry["history"] = [{k: h.get(k) for k in ("step", "val_frame_mse", "cpu_seconds")} for h in ckpt["history"]]
    return entry


def record_twin_pair(path: Path, checkpoint: Path, test) -> Path:
    """A Rerun recording (viz/twin_view.py) of the held-out drive with the most probe onsets and its twin
    through the network of `checkpoint`: marks, predictions from each history, each layer's state apart."""
    import torch

    from collect import keys
    from report.memory import event_gains, twin_predictions
    from viz.sink import open_recording
    from viz.twin_view import log_twin_pair, twin_blueprint

    episode = max(range(test.num_episodes), key=lambda e: len(test.probe_events(e)))
    twins = twin_episodes(test, [episode])
    model, _ = load_model(checkpoint)
    own, other = twin_predictions(model, twins)
    gains = event_gains(own, other, twins)
    actions = torch.from_numpy(np.ascontiguousarray(twins.actions, dtype=np.float32))
    with torch.no_grad():
        states, _ = model.trace(torch.from_numpy(twins.frames.astype(np.float32)).unsqueeze(2), actions)
        twin_states, _ = model.trace(torch.from_numpy(twins.twin_frames.astype(np.float32)).unsqueeze(2), actions)
    ep = test.episode(episode)
    t = twins.frames.shape[1]
    roles = {int(m): int(r) for m, r in zip(ep[keys.MARK][:t], ep[keys.MARK_ROLE][:t]) if m >= 0}
    sink = open_recording("linetracer-report", "file", path, twin_blueprint(len(states)))
    try:
        log_twin_pair(sink.stream, frames=twins.frames[0], twin_frames=twins.twin_frames[0], predicted=own[0],
                      twin_predicted=other[0], marks=twins.marks[0], twin_marks=twins.twin_marks[0], roles=roles,
                      states=[s[0].numpy() for s in states], twin_states=[s[0].numpy() for s in twin_states],
                      onsets=[e.onset for e in twins.events], gains=[float(g) for g in gains], dt_s=DT_S)
    finally:
        sink.close()
    return path


# --- claim 7 --------------------------------------------------------------------------------------
def _per_seed(results: dict, run: CueRun, seeds) -> list:
    return [summaries_of(results[run.name(s)]) for s in seeds if run.name(s) in results]


def _find(preset: str, short: bool = False, model: str = "mtafa") -> CueRun:
    return next(r for r in CUE_RUNS if r.model == model and r.preset == preset and r.short == short)


def cue_verdicts(results: dict, seeds) -> tuple[list[tuple[str, str, str]], dict]:
    """Claim 7's verdicts (report/cue.py's rules) from {run name: measure entry}; also the numbers."""
    long_runs = [r for r in CUE_RUNS if not r.short]
    by_run = {r.label: _per_seed(results, r, seeds) for r in long_runs}
    by_run = {k: v for k, v in by_run.items() if v}
    powered = power_control(by_run)
    shortest = min((s[0].delay_steps for v in by_run.values() for s in v if s), default=0)
    best = max(by_run, key=lambda k: min((s[0].low for s in by_run[k] if s), default=-math.inf), default="")
    verdicts = [("power control: at the shortest delay some network's gain interval lies above 0 in every seed",
                 HOLDS if powered else FAILS,
                 f"shortest delay {shortest} steps; best lower bound: {best} "
                 + ", ".join(f"{s[0].low:.4f}" for s in by_run.get(best, []) if s))]
    slow, learned, tau1 = _find("slow"), _find("learned"), _find("tau1")
    candidates = {r.label: _per_seed(results, r, seeds) for r in (slow, learned)}
    reference = _per_seed(results, tau1, seeds)
    if reference and all(candidates.values()):
        verdict, diffs = title_verdict(candidates, reference, powered)
    else:
        verdict, diffs = OPEN, {}
    verdicts.append((f"7a. at delays >= {LONG_DELAY} steps ({LONG_DELAY * DT_S:.0f} s) the slow or learned-tau network "
                     f"keeps more of the cue than tau = 1 (gain higher by > {MARGIN} in every seed)", verdict,
                     "; ".join(f"{k}: gain minus tau = 1's, per seed " + ", ".join(f"{d:+.4f}" for d in v)
                               for k, v in diffs.items()) or "not run"))
    # Not a rule fixed before the run (added after the first seed's numbers, labelled so): whether an effect of
    # MARGIN is excluded, i.e. at every long delay and seed the candidate's upper bound minus tau = 1's lower
    # bound is below MARGIN.
    bounds = {}
    for label, per_seed in candidates.items():
        for summaries, ref in zip(per_seed, reference):
            for s in summaries:
                r = next((x for x in ref if x.delay_steps == s.delay_steps), None)
                if s.delay_steps >= LONG_DELAY and r is not None:
                    bounds.setdefault(label, []).append(s.high - r.low)
    if bounds:
        excluded = all(b < MARGIN for v in bounds.values() for b in v)
        verdicts.append((f"7a, post hoc (not a rule fixed before the run): an advantage of {MARGIN} over tau = 1 at "
                         f"delays >= {LONG_DELAY} is excluded by the intervals", HOLDS if excluded else OPEN,
                         "largest upper bound of the difference " + ", ".join(f"{k}: {max(v):+.4f}" for k, v in bounds.items())))
    shares = {r.label: [{int(d): v for d, v in results[r.name(s)].get("layer_shares", {}).items()}
                        for s in seeds if r.name(s) in results] for r in (slow, learned)}
    lv, pairs = layer_verdict({k: v for k, v in shares.items() if v},
                              {k: v for k, v in candidates.items() if v}) if any(shares.values()) else (OPEN, {})
    verdicts.append(("7b. the top layer carries more of the kept gain than layer 1 (state swap at mid-gap)", lv,
                     "; ".join(f"{k}: (layer 1, top) shares " + ", ".join(f"({b:.2f}, {t:.2f})" for b, t in v)
                               for k, v in pairs.items() if v) or "no delay's gain interval excludes 0"))
    mtrnn = _find("slow_cell")
    mtrnn_seeds, slow_seeds = _per_seed(results, mtrnn, seeds), _per_seed(results, slow, seeds)
    if reference and mtrnn_seeds:
        form_verdict, form_diffs = title_verdict({mtrnn.label: mtrnn_seeds}, reference, powered)
        versus_slow = long_delay_difference(mtrnn_seeds, slow_seeds)
        form_evidence = ("gain minus tau = 1's, per seed " + ", ".join(f"{d:+.4f}" for d in form_diffs[mtrnn.label])
                         + ("; minus the paper's form (slow tau)'s " + ", ".join(f"{d:+.4f}" for d in versus_slow)
                            if versus_slow else ""))
    else:
        form_verdict, form_evidence, form_diffs, versus_slow = OPEN, "not run", {}, []
    seventh_e = (f"7e. with the MTRNN form (the cell leaks too; not the paper's Eq 9) the slow network keeps more "
                 f"of the cue than tau = 1 at delays >= {LONG_DELAY} steps (7a's rule)", form_verdict, form_evidence)
    short = _find("learned", short=True)
    long_taus = [results[learned.name(s)]["taus"] for s in seeds if learned.name(s) in results and short.name(s) in results]
    short_taus = [results[short.name(s)]["taus"] for s in seeds if learned.name(s) in results and short.name(s) in results]
    verdicts.append((f"7c. the learned top-layer tau is larger after drives with delays up to 100 than up to "
                     f"{max(SHORT_DELAYS)}", learned_tau_verdict(long_taus, short_taus),
                     "top tau per seed " + ", ".join(f"{lo[-1]:.2f} vs {sh[-1]:.2f}" for lo, sh in zip(long_taus, short_taus))
                     if long_taus else "not run"))
    verdicts.append(seventh_e)
    numbers = {"powered": powered, "differences": diffs, "layer_shares": pairs,
               "mtrnn_form": {"minus_tau1": form_diffs.get(mtrnn.label, []), "minus_slow": versus_slow},
               "learned_taus": {"long": long_taus, "short": short_taus},
               "retention": {k: [results[r.name(s)]["retention"] for s in seeds if r.name(s) in results]
                             for k, r in ((r.label, r) for r in long_runs)}}
    return verdicts, numbers


def power_text(results: dict, seeds) -> tuple[str, dict]:
    """The power calculation: the held-out drives a gain the size of the shortest delay's would need to be found
    (from the larger of the shortest and the longest delay's episode-level sd), and the long delays' measured
    interval widths."""
    rows = []
    for run in CUE_RUNS:
        if run.short:
            continue
        for summaries in _per_seed(results, run, seeds):
            if len(summaries) >= 2 and math.isfinite(summaries[0].mean) and summaries[0].mean > 0:
                # The spread of a real gain across drives is the shortest delay's (where there is one); the
                # longest delay's is used when larger.
                rows.append((summaries[0].mean, float(np.nanmax([summaries[0].sd, summaries[-1].sd])),
                             summaries[-1].episodes, (summaries[-1].high - summaries[-1].low) / 2))
    if not rows:
        return "No network's gain at the shortest delay was above 0: no power calculation.", {}
    effect = float(np.median([r[0] for r in rows]))
    sd = float(np.nanmax([r[1] for r in rows])) if any(math.isfinite(r[1]) for r in rows) else math.nan
    have = min(r[2] for r in rows)
    need = episodes_for_power(effect, sd) if math.isfinite(sd) else 0
    widest = float(np.nanmax([r[3] for r in rows]))
    largest = max(rows, key=lambda r: r[0])
    need_largest = episodes_for_power(largest[0], largest[1]) if math.isfinite(largest[1]) else 0
    smallest = min(r[0] for r in rows)
    text = (f"**Power** (planned): the shortest delay's gains run {smallest:.4f}-{largest[0]:.4f} (median {effect:.4f}) "
            f"with an episode-level sd up to {sd:.4f}; n >= (2 t sd / gain)^2 held-out drives give a 95% interval of "
            f"half the gain's width: {need} drives for the median gain, {need_largest} for the largest; {have} are "
            f"scored. (Measured: at the longest delay every interval's half-width is at most {widest:.4f}, so a gain "
            f"a tenth of the smallest shortest-delay gain, {smallest / 10:.4f}, would have excluded 0 "
            + ("there.)" if widest < smallest / 10 else "there only where the spread stays this small.)"))
    return text, {"effect": effect, "sd": sd, "needed": need, "needed_largest": need_largest, "have": have,
                  "longest_half_width": widest}


def gain_figure(ctx: Context, results: dict) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.4))
    for run in CUE_RUNS:
        per_seed = _per_seed(results, run, ctx.cfg.seeds)
        if not per_seed:
            continue
        delays = [s.delay_steps for s in per_seed[0]]
        means = np.array([[s.mean for s in seed] for seed in per_seed if len(seed) == len(delays)])
        m = np.nanmean(means, 0)
        ax.plot(delays, m, marker="o", label=run.label + (" (short data)" if run.short else ""), lw=1.2)
        if len(means) > 1:
            ax.fill_between(delays, np.nanmin(means, 0), np.nanmax(means, 0), alpha=0.15)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xscale("log")
    # linear within +-0.01 (MARGIN), logarithmic beyond: the long delays' gains are 10-100x below the shortest's
    ax.set_yscale("symlog", linthresh=MARGIN)
    ax.set_xlabel("cue-to-probe delay D (control steps of 0.02 s)")
    ax.set_ylabel("memory gain (probe-pixel MSE)")
    ax.set_title("Gain against delay: mean over seeds, band = range", fontsize=9)
    ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)  # below: the lines fill the axes
    return figures._save(fig, ctx.figure_dir, "cue_gain.png")


def tau_figure(ctx: Context, long_taus: list, short_taus: list) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.8, 3.2))
    for taus, label, x in ((short_taus, f"delays <= {max(SHORT_DELAYS)}", max(SHORT_DELAYS)), (long_taus, "delays <= 100", 100)):
        for seed in taus:
            for layer, tau in enumerate(seed):
                ax.scatter([x], [tau], color=f"C{layer}", s=14, label=f"layer {layer + 1}" if x == 100 and seed is taus[0] else None)
    ax.set_xlabel("the training drives' longest delay (steps)")
    ax.set_ylabel("learned tau")
    ax.set_xticks([max(SHORT_DELAYS), 100])
    ax.legend(fontsize=7)
    ax.set_title("Learned tau per layer (each seed a dot)", fontsize=9)
    return figures._save(fig, ctx.figure_dir, "cue_learned_tau.png")


def cue_table(results: dict, seeds) -> list[str]:
    lines = ["| network | delay D | gain, mean over seeds | per seed: mean [95% interval over drives] | drives |",
             "|---|---:|---:|---|---:|"]
    for run in CUE_RUNS:
        per_seed = _per_seed(results, run, seeds)
        if not per_seed:
            lines.append(f"| {run.label} | - | not run | | |")
            continue
        for i, s0 in enumerate(per_seed[0]):
            cells = [seed[i] for seed in per_seed if i < len(seed)]
            lines.append(f"| {run.label}{' (D <= 25 data)' if run.short else ''} | {s0.delay_steps} | "
                         f"{np.nanmean([c.mean for c in cells]):+.4f} | "
                         + ", ".join(f"{c.mean:+.4f} [{c.low:+.4f}, {c.high:+.4f}]" for c in cells)
                         + f" | {s0.episodes} |")
    return lines


def cue_delay(ctx: Context) -> Claim:
    from report.retention import context_retention

    claim = Claim(7, "Longer-term context (the title claim), where remembering pays: the cue-delay task",
                  "Title, sections 3.2 and 5: the multiple time-scales keep longer-term context; the slow upper "
                  "layers hold what the robot went through after the input has forgotten it.",
                  uses="every network of report/cue.py CUE_RUNS, each warm-started from the report's run of its "
                       "model and seed and trained on cue-delay drives, at every seed; 7d: the old variant probe")
    results = (ctx.cue or {}).get("runs", {})
    seeds = ctx.cfg.seeds
    budget = ctx.cfg.budget
    claim.body += [
        "On a cue-delay track a cue mark beside the line (left or right, drawn per pair) is followed D control steps "
        "later by a probe mark on the same side; the controller never sees the marks (they lie beyond the line "
        "sensors). Every drive has a twin, the same poses and actions read through the floor with each side "
        "flipped. The *gain* at a probe's first frame is the error on its pixels given the twin's history minus "
        "given the drive's own (report/memory.py): 0 for a network that keeps nothing of the cue. Networks are "
        f"trained on {budget.cue_episodes} cue drives of {budget.cue_steps} steps ({budget.cue_train_steps} steps, "
        f"batch {budget.cue_batch}, chunks of {budget.cue_window} frames so the gradient reaches from each probe "
        f"back to its cue, lr {budget.cue_lr}) and scored on {budget.cue_test_episodes} held-out drives of other "
        "tracks; an interval is the 95% t-interval over drives (each drive's events averaged first). The rules are "
        "report/cue.py's docstring, fixed before the run.", "",
        f"**A departure from the paper's loss**: the cue networks train with `--onset-weight {budget.cue_onset_weight:g}`, "
        f"a mark's pixels in the frame where it enters the view weigh {budget.cue_onset_weight + 1:g} ordinary ones. A "
        "probe's first frame is the only one where its cue pays, its pixels are 0.01% of all pixels: with the paper's loss "
        "alone no network learned to keep a cue that has left the view (every mean gain at D >= 25 between -0.0023 "
        "and +0.0007 in the first full report with the experiment). The validation next-frame error is the plain one.", ""]
    if not results:
        claim.verdicts.append(("the cue-delay experiment", OPEN, "not run"))
    else:
        verdicts, numbers = cue_verdicts(results, seeds)
        claim.verdicts += verdicts
        power, power_numbers = power_text(results, seeds)
        numbers["power"] = power_numbers
        claim.numbers["cue"] = numbers
        claim.body += cue_table(results, seeds) + ["", power, ""]
        claim.body += [f"![gain against delay](figures/{gain_figure(ctx, results)})", ""]
        if numbers["learned_taus"]["long"]:
            claim.body += [f"![learned tau](figures/{tau_figure(ctx, numbers['learned_taus']['long'], numbers['learned_taus']['short'])})", ""]
        cpu = sum(h[-1].get("cpu_seconds") or 0 for h in (r.get("history") or [{}] for r in results.values()) if h)
        claim.body += [f"Training the cue networks cost {cpu / 60:.1f} CPU-minutes in all. `{CUE_RECORDING}` (open it "
                       "with `rerun`) shows a held-out twin pair through the slow-tau network of the first seed: "
                       "both drives' frames with their marks, the predictions from each history, and how far each "
                       "layer's state has parted between them.", ""]
    old = context_retention(ctx)
    claim.verdicts += [(f"7d. {s}", v, e) for s, v, e in old.verdicts]
    claim.numbers["variant_probe"] = old.numbers
    claim.body += ["### 7d. The old design: which stadium track was just driven (no reward for remembering)", ""] + old.body
    return claim
