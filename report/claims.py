"""The six claims of the report: each a function from the data, models and evaluation to a `Claim`
(verdict rules: `report.context`)."""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from report import analysis, figures
from report.config import REPORT_VARIANTS, STADIUM_VARIANTS, TAU_PRESETS
from report.context import FAILS, HOLDS, OPEN, Claim, Context, mean_sd, overall, ratio_text, seed_comparison
from train.evaluate import evaluate_model

VARIANT_REGION = (-2.0, -0.5, 1.0, 1.5)  # x0, x1, y0, y1 (section 4.2)
VARIANT_POINT = (0.0, 0.5)  # where the paper compares the variants' representations
PLACE_STEPS = (0, 10, 20, 30, 40)  # every 0.2 s for 0.8 s
DT_S = 0.02
MODEL_LABELS = {"copy_last": "copy-last-frame", "mtafa": "MT-AFA-PredNet", "prednet": "PredNet (no action)",
                "lstm": "LSTM", "lstm_action": "LSTM + action"}


# --- 1. prediction quality ------------------------------------------------------------------------
def prediction_quality(ctx: Context) -> Claim:
    claim = Claim(1, "Prediction quality", "Figures 3-4, Table 3: MT-AFA-PredNet predicts the next frame better "
                  "than a single-layer LSTM without the action.")
    seeds, ev = ctx.cfg.seeds, ctx.evaluation["runs"]
    models = ["copy_last", "mtafa", "prednet", "lstm", "lstm_action"]

    def per_seed(model: str, track: str | None, metric: str) -> list[float]:
        out = []
        for s in seeds:
            entry = ev[ctx.run_name("mtafa" if model == "copy_last" else model, s)]
            tracks = entry["copy_last"] if model == "copy_last" else entry["tracks"]
            out.append(overall(tracks, metric) if track is None else tracks[track][metric])
        return out

    tracks = [t for t in REPORT_VARIANTS if t in ev[ctx.run_name("mtafa", seeds[0])]["tracks"]]
    for metric, label, scale in (("mse_soft", "next-frame MSE x 1000", 1000), ("rms_eq11_soft", "RMS (Eq 11) x 100", 100)):
        claim.body += [f"**{label}**, held-out episodes, mean ± sd over seeds {list(seeds)}:", "",
                       "| track | " + " | ".join(MODEL_LABELS[m] for m in models) + " |",
                       "|---|" + "---:|" * len(models)]
        for track in tracks + [None]:
            cells = [mean_sd(per_seed(m, track, metric), scale) for m in models]
            claim.body.append(f"| {track or '**all**'} | " + " | ".join(cells) + " |")
        claim.body.append("")
    ratios = {m: [a / b for a, b in zip(per_seed("mtafa", None, "mse_soft"), per_seed(m, None, "mse_soft"))]
              for m in models if m != "mtafa"}
    rms_lstm = [[a / b for a, b in zip(per_seed("mtafa", t, "rms_eq11_soft"), per_seed("lstm", t, "rms_eq11_soft"))]
                for t in tracks]
    lstm_all_tracks = all(np.mean(r) < 1 for r in rms_lstm)
    verdict = seed_comparison(ratios["lstm"])
    if verdict == HOLDS and not lstm_all_tracks:
        verdict = OPEN
    claim.verdicts.append(("MT-AFA-PredNet has a lower error than the LSTM (Table 3)", verdict,
                           f"MSE ratio {ratio_text(ratios['lstm'])}; lower mean RMS on "
                           f"{sum(np.mean(r) < 1 for r in rms_lstm)} of {len(tracks)} tracks"))
    for m in ("copy_last", "lstm_action", "prednet"):
        claim.verdicts.append((f"... and than {MODEL_LABELS[m]}", seed_comparison(ratios[m]),
                               f"MSE ratio {ratio_text(ratios[m])}"))
    claim.numbers = {"mse_ratio_to": ratios}
    claim.body.append(_strip(ctx))
    return claim


def _strip(ctx: Context) -> str:
    """Actual vs predicted frames along a held-out junction drive, through the first fork."""
    name = ctx.run_name("mtafa", ctx.cfg.seeds[0])
    track, episode = ctx.example_episode(name, "junction")
    ep = ctx.dataset.episode(episode)
    tr = ctx.trace(name, episode)
    at_fork = np.flatnonzero(ep[keys.LABEL_AT_FORK][:len(tr.predictions)])
    start = max(int(at_fork[0]) - 20, 0) if len(at_fork) else 0
    ks = [k for k in range(start, start + 120, 10) if k + 1 < len(tr.predictions)] or [0]
    actual = ep[keys.IMAGE][[k + 1 for k in ks]].astype(float)  # frame k + 1, which step k predicts
    predicted = tr.predictions[ks]
    png = figures.image_strip(ctx.figure_dir, "prediction_strip.png",
                              [("actual", actual), ("predicted", predicted), ("|error|", np.abs(actual - predicted))],
                              [(k + 1) * DT_S for k in ks],
                              f"episode {episode} ({track}), MT-AFA-PredNet seed {ctx.cfg.seeds[0]}: frame k+1 "
                              "and its prediction from frames <= k")
    return f"![actual vs predicted frames](figures/{png})\n"


# --- 2. slower upper layers -----------------------------------------------------------------------
def slower_layers(ctx: Context) -> Claim:
    claim = Claim(2, "Slower upper layers", "Figures 5-7: the representation of the upper layers changes "
                  "more slowly, the more so with a larger tau.")
    seeds = ctx.cfg.seeds
    changes: dict[str, list[list[float]]] = {}  # run -> per episode, per layer
    names = [ctx.run_name("mtafa", s) for s in seeds] + [ctx.run_name("mtafa", seeds[0], p) for p in TAU_PRESETS[1:]]
    for name in names:
        changes[name] = [analysis.layer_changes(ctx.trace(name, e)) for e in ctx.val_episodes(name)]
    mean = {name: np.nanmean(np.asarray(v), 0) for name, v in changes.items()}  # (L,)
    layers = len(next(iter(mean.values())))
    claim.body += ["Mean relative step-to-step change of R_l, sum_t |R_l(t) - R_l(t-1)|_1 / sum_t |R_l(t)|_1, "
                   "over each run's held-out episodes:", "",
                   "| run | taus | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |",
                   "|---|---|" + "---:|" * layers]
    for name in names:
        taus = ctx.model(name)[0].config.taus
        claim.body.append(f"| {name} | {'/'.join(f'{t:g}' for t in taus)} | "
                          + " | ".join(f"{v:.4f}" for v in mean[name]) + " |")
    falling = [bool(np.all(np.diff(mean[ctx.run_name("mtafa", s)]) < 0)) for s in seeds]
    verdict = HOLDS if all(falling) else FAILS if not any(falling) else OPEN
    claim.verdicts.append(("the change falls from layer to layer (Table 1 taus)", verdict,
                           f"monotone in {sum(falling)} of {len(seeds)} seeds"))
    # The paper's own reading of Figure 7: the top layer "remains steady" compared with the other two.
    steadiest = [bool(mean[ctx.run_name("mtafa", s)][-1] < mean[ctx.run_name("mtafa", s)][:-1].min()) for s in seeds]
    claim.verdicts.append(("the top layer changes least (Figure 7's reading)",
                           HOLDS if all(steadiest) else FAILS if not any(steadiest) else OPEN,
                           f"in {sum(steadiest)} of {len(seeds)} seeds"))
    top = {p: mean[ctx.run_name("mtafa", seeds[0], p)][-1] for p in TAU_PRESETS}
    # One seed per preset: the gap between the extremes must exceed twice the seed spread of table1's
    # top layer, or the order is noise.
    table1_top = [mean[ctx.run_name("mtafa", s)][-1] for s in seeds]
    spread = 2 * float(np.std(table1_top, ddof=1)) if len(seeds) > 1 else 0.0
    order = top["figures"] < top["table1"] < top["tau1"] and top["tau1"] - top["figures"] > spread
    reverse = top["figures"] > top["table1"] > top["tau1"] and top["figures"] - top["tau1"] > spread
    claim.verdicts.append(("the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)",
                           HOLDS if order else FAILS if reverse else OPEN,
                           "top-layer change " + ", ".join(f"{p} {v:.4f}" for p, v in top.items())
                           + f" (seed {seeds[0]}); twice the seed spread of table1: {spread:.4f}"))
    claim.numbers = {"layer_change": {k: v.tolist() for k, v in mean.items()}}
    claim.body.append(_unit_images(ctx, names[0]))
    return claim


def _unit_images(ctx: Context, name: str) -> str:
    """The image the first GU of each layer generates along a drive (Figures 5-7)."""
    track, episode = ctx.example_episode(name, "base")
    tr = ctx.trace(name, episode)
    ks = list(range(0, len(tr.predictions), max(len(tr.predictions) // 12, 1)))[:12]
    frames = ctx.dataset.episode(episode)[keys.IMAGE][ks].astype(float)
    rows = [("frame", frames)]
    for l, images in enumerate(tr.unit_images):
        rows.append((f"layer {l + 1}\nGU 1", images[ks, 0].mean(1)))  # (K, h, w): channel mean
    png = figures.image_strip(ctx.figure_dir, "first_unit_images.png", rows, [k * DT_S for k in ks],
                              f"{name}, episode {episode} ({track}): image generated by the first GU of each layer "
                              "(channel mean above layer 1, each row on its own scale)", vmax=None)
    return f"![first GU images](figures/{png})\n"


# --- 3. line variants -----------------------------------------------------------------------------
def line_variants(ctx: Context) -> Claim:
    claim = Claim(3, "Line variants", "Figures 8-12: the variants' driven paths differ only in the region; "
                  "at the same place after it, the GU representations differ mostly on the first layer.")
    variants = [v for v in STADIUM_VARIANTS if v in ctx.dataset.variants]
    paths = {v: [ctx.dataset.episode(e)[keys.POSE][:, :2] for e in range(ctx.dataset.num_episodes)
                 if ctx.dataset.episode_variants[e] == v] for v in variants}
    png = figures.trajectories(ctx.figure_dir, "variant_paths.png", paths, VARIANT_REGION, VARIANT_POINT)
    claim.body.append(f"![driven paths of the variants](figures/{png})\n")
    per_seed = []
    for s in ctx.cfg.seeds:
        name = ctx.run_name("mtafa", s)
        states, places = {}, {}
        for v in variants:
            episodes = ctx.val_episodes(name, v) or [e for e in range(ctx.dataset.num_episodes)
                                                     if ctx.dataset.episode_variants[e] == v]
            e = episodes[0]
            tr = ctx.trace(name, e)
            pose = ctx.dataset.episode(e)[keys.POSE][:len(tr.predictions)]
            k0 = min(analysis.nearest_pass(pose, VARIANT_POINT, VARIANT_REGION), len(pose) - 1 - PLACE_STEPS[-1])
            ks = [max(k0, 0) + d for d in PLACE_STEPS]
            states[v] = [u[ks] for u in tr.units]  # per layer (K, N, C, h, w)
            places[v] = (e, ks, pose[ks[0], :2].tolist())
        per_seed.append(analysis.variant_differences(states))
        if s == ctx.cfg.seeds[0]:
            claim.body.append(_variant_states(ctx, name, states, places))
    diffs = np.asarray(per_seed)  # (seeds, L)
    layers = diffs.shape[1]
    claim.body += ["Relative difference between the variants' GU states R^d_l at the same places (mean pairwise "
                   "L1 distance / mean L1 size), per seed:", "",
                   "| seed | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |", "|---|" + "---:|" * layers]
    for s, row in zip(ctx.cfg.seeds, diffs):
        claim.body.append(f"| {s} | " + " | ".join(f"{v:.3f}" for v in row) + " |")
    first = [bool(np.argmax(row) == 0) for row in diffs]
    verdict = HOLDS if all(first) else FAILS if not any(first) else OPEN
    claim.verdicts.append(("the variants' representations differ most on the first layer", verdict,
                           f"layer 1 largest in {sum(first)} of {len(first)} seeds; mean per layer "
                           + " / ".join(f"{v:.3f}" for v in diffs.mean(0))))
    claim.numbers = {"variant_difference": diffs.tolist()}
    return claim


def _variant_states(ctx: Context, name: str, states: dict, places: dict) -> str:
    rows = []
    for l in range(len(next(iter(states.values())))):
        for v, per_layer in states.items():
            rows.append((f"{v}\nlayer {l + 1}", per_layer[l][:, 0].mean(1)))  # GU 1, channel mean (K, h, w)
    where = "; ".join(f"{v}: episode {e}, step {ks[0]} at ({xy[0]:.2f}, {xy[1]:.2f})" for v, (e, ks, xy) in places.items())
    png = figures.image_strip(ctx.figure_dir, "variant_states.png", rows, [d * DT_S for d in PLACE_STEPS],
                              f"{name}: GU 1 of each layer after passing {VARIANT_POINT} (channel mean, own scale)",
                              vmax=None)
    return f"![GU states of the variants at the same place](figures/{png})\n\nPlaces: {where}.\n"


# --- 4. scenario coding ---------------------------------------------------------------------------
def scenario_coding(ctx: Context, warmup: int = 50, every: int = 5) -> Claim:
    claim = Claim(4, "Scenario coding", "Section 4.5, Figure 21: the top-layer GU state tells which driving "
                  "scenario (here: which track) the robot is on.")
    names = list(ctx.dataset.variants)
    claim.body += ["Accuracy of a linear probe (multinomial logistic regression) trained on the training "
                   f"episodes' states and tested on the held-out episodes (every {every}th step after the "
                   f"first {warmup}; chance: the most frequent track among the tested steps):", "",
                   "| seed | chance | raw frame | layer 1 R_1 | top layer R_L |", "|---|---:|---:|---:|---:|"]
    rows = []
    for s in ctx.cfg.seeds:
        name = ctx.run_name("mtafa", s)
        sets = {}
        for part, episodes in (("train", ctx.train_episodes(name)), ("test", ctx.val_episodes(name))):
            feats: dict[str, list] = {"frame": [], "bottom": [], "top": []}
            labels = []
            for e in episodes:
                tr = ctx.trace(name, e)
                ks = np.arange(min(warmup, len(tr.predictions) // 2), len(tr.predictions), every)
                feats["frame"].append(ctx.dataset.episode(e)[keys.IMAGE][ks].reshape(len(ks), -1).astype(np.float32))
                feats["bottom"].append(tr.mixed[0][ks].reshape(len(ks), -1))
                feats["top"].append(tr.mixed[-1][ks].reshape(len(ks), -1))
                labels.append(np.full(len(ks), names.index(ctx.dataset.episode_variants[e])))
            sets[part] = ({k: np.concatenate(v) for k, v in feats.items()}, np.concatenate(labels))
        ctx.forget_traces()
        (train_x, train_y), (test_x, test_y) = sets["train"], sets["test"]
        chance = float(np.bincount(test_y).max() / len(test_y))
        acc = {k: analysis.linear_probe(train_x[k], train_y, test_x[k], test_y, len(names), seed=s)
               for k in ("frame", "bottom", "top")}
        rows.append({"seed": s, "chance": chance, **acc, "tested": int(len(test_y))})
        claim.body.append(f"| {s} | {chance:.3f} | {acc['frame']:.3f} | {acc['bottom']:.3f} | {acc['top']:.3f} |")
    # A binomial standard error on the tested steps (steps of one episode are correlated: a lower bound).
    above = [r["top"] > r["chance"] + 3 * np.sqrt(r["chance"] * (1 - r["chance"]) / r["tested"]) for r in rows]
    claim.verdicts.append(("the top-layer state tells the track far above chance", HOLDS if all(above) else
                           FAILS if not any(above) else OPEN,
                           "top-layer accuracy " + ", ".join(f"{r['top']:.3f}" for r in rows)
                           + " vs chance " + ", ".join(f"{r['chance']:.3f}" for r in rows)))
    better = [r["top"] > max(r["bottom"], r["frame"]) for r in rows]
    claim.verdicts.append(("... and better than the bottom layer and the raw frame", HOLDS if all(better) else
                           FAILS if not any(better) else OPEN, f"top best in {sum(better)} of {len(rows)} seeds"))
    claim.numbers = {"probe": rows}
    return claim


# --- 5. action modulation -------------------------------------------------------------------------
def action_modulation(ctx: Context) -> Claim:
    claim = Claim(5, "Action modulation", "Section 3.3: the generative units specialise by motor action "
                  "through the attention (Eq 5).")
    rows = []
    for s in ctx.cfg.seeds:
        name = ctx.run_name("mtafa", s)
        attention, classes, branch = [], [], []
        for e in ctx.val_episodes(name):
            tr = ctx.trace(name, e)
            ep = ctx.dataset.episode(e)
            n = len(tr.attention)
            attention.append(tr.attention)
            classes.append(analysis.turn_classes(ep[keys.ACTION][:n]))
            fork = ep[keys.LABEL_AT_FORK][:n]
            branch.append(np.where(fork, ep[keys.LABEL_BRANCH_CHOICE][:n], -1))
        attention, classes, branch = np.concatenate(attention), np.concatenate(classes), np.concatenate(branch)
        by_turn = analysis.attention_by_class(attention, classes, analysis.TURN_CLASSES)
        branches = tuple(ctx.dataset.vocab[keys.VOCAB_BRANCH])
        by_branch = analysis.attention_by_class(attention, branch, branches)
        rows.append({"seed": s, "by_turn": by_turn, "by_branch": by_branch,
                     "specialisation": analysis.specialisation(by_turn)})
        if s == ctx.cfg.seeds[0]:
            claim.body.append(_attention_plot(ctx, name))
        ctx.forget_traces()
    first = rows[0]
    layers = len(next(iter(first["by_turn"].values()))["mean"]) if first["by_turn"] else 0
    claim.body += [f"Mean attention weight of each unit (seed {first['seed']}, held-out episodes), by turning "
                   f"direction of the wheel command (|right - left| / mean > {analysis.TURN_THRESHOLD}) and, at "
                   "forks, by the branch taken:", "",
                   "| class | steps | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |",
                   "|---|---:|" + "---|" * layers]
    for label, table in (("turn", first["by_turn"]), ("fork", first["by_branch"])):
        for cls, v in table.items():
            claim.body.append(f"| {label}: {cls} | {v['count']} | "
                              + " | ".join(" / ".join(f"{w:.2f}" for w in v["mean"][l]) for l in range(layers)) + " |")
    claim.body.append("")
    gaps = [max((x["max_gap"] for x in r["specialisation"]), default=0.0) for r in rows]
    switch = [any(x["switches"] and x["max_gap"] >= 0.1 for x in r["specialisation"]) for r in rows]
    claim.verdicts.append(("a layer's dominant unit differs between left and right turns (weight gap >= 0.1)",
                           HOLDS if all(switch) else FAILS if max(gaps, default=0) < 0.05 or not any(switch) else OPEN,
                           f"in {sum(switch)} of {len(rows)} seeds; largest gap per seed "
                           + ", ".join(f"{g:.2f}" for g in gaps)))
    claim.numbers = {"attention": rows}
    return claim


def _attention_plot(ctx: Context, name: str) -> str:
    track, e = ctx.example_episode(name, "junction")
    tr = ctx.trace(name, e)
    n = min(len(tr.attention), 500)
    actions = ctx.dataset.episode(e)[keys.ACTION][:n]
    png = figures.attention_timeline(ctx.figure_dir, "attention.png", np.arange(n) * DT_S, tr.attention[:n], actions,
                                     f"{name}, episode {e} ({track}): attention over the units (Eq 5) and the "
                                     "wheel commands")
    return f"![attention weights and wheel commands](figures/{png})\n"


# --- 6. ego-motion matters ------------------------------------------------------------------------
def ego_motion(ctx: Context) -> Claim:
    claim = Claim(6, "Ego-motion matters", "Section 3: at junctions only the action tells which way the "
                  "image will move, so the action must lower the error there.")
    ev = ctx.evaluation["runs"]
    seeds = ctx.cfg.seeds
    track = "junction"
    if track not in ev[ctx.run_name("mtafa", seeds[0])]["tracks"]:
        claim.body.append("No held-out junction episodes: nothing to compare.")
        claim.verdicts.append(("the action lowers the junction-frame error", OPEN, "no junction episodes"))
        return claim

    def junction(model: str) -> list[float]:
        return [ev[ctx.run_name(model, s)]["tracks"][track]["junction_mse_soft"] for s in seeds]

    frozen = []
    for s in seeds:  # the same MT-AFA-PredNet with the action held at its episode mean
        name = ctx.run_name("mtafa", s)
        model = ctx.model(name)[0]
        frozen.append(evaluate_model(_FrozenAction(model), ctx.dataset, ctx.val_episodes(name, track), 1, 10 ** 9)
                      ["junction_mse_soft"])
    values = {"mtafa": junction("mtafa"), "mtafa, action frozen": frozen, "prednet": junction("prednet"),
              "lstm_action": junction("lstm_action"), "lstm": junction("lstm")}
    claim.body += ["Next-frame MSE x 1000 on the junction frames of held-out junction-track episodes (mean ± sd "
                   "over seeds); \"action frozen\" is the same trained MT-AFA-PredNet given each episode's mean "
                   "wheel command at every step:", "", "| model | junction MSE x 1000 |", "|---|---:|"]
    for label, v in values.items():
        claim.body.append(f"| {label} | {mean_sd(v, 1000)} |")
    claim.body.append("")
    pairs = (("MT-AFA-PredNet < PredNet without action", "mtafa", "prednet"),
             ("MT-AFA-PredNet < itself with the action frozen", "mtafa", "mtafa, action frozen"),
             ("LSTM + action < LSTM", "lstm_action", "lstm"))
    for statement, a, b in pairs:
        ratios = [x / y for x, y in zip(values[a], values[b])]
        claim.verdicts.append((statement + " on junction frames", seed_comparison(ratios), f"ratio {ratio_text(ratios)}"))
    claim.numbers = {"junction_mse": values}
    return claim


class _FrozenAction(torch.nn.Module):
    """A predictor that sees, instead of each action, the sequence's mean action."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.inner = model

    def forward(self, frames: torch.Tensor, actions: torch.Tensor):
        return self.inner(frames, actions.mean(1, keepdim=True).expand_as(actions))

    def init_state(self, batch: int):
        return self.inner.init_state(batch)

    def step(self, frame, action, state, return_internals: bool = False):
        return self.inner.step(frame, action, state, return_internals)


CLAIMS = (prediction_quality, slower_layers, line_variants, scenario_coding, action_modulation, ego_motion)
