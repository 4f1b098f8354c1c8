"""The report's claims, in order (CLAIMS), and claims 1, 4 and 6: prediction quality, scenario coding and
ego-motion. Claims 2 (report/layers.py), 3 (report/variants.py), 5 (report/attention.py) and 7, the title
claim (the cue-delay experiment: report/cue.py's rules, report/cue_stage.py; its old variant probe, 7d:
report/retention.py), have modules of their own; every module states its verdict rules.

Rules of claim 4, fixed here before any number (each held-out episode is one sample: its steps share one
state's history, so counting them as independent would make any small bias "far above chance"):
- a linear probe trained on the training episodes' states at every SCENARIO_EVERY-th step reads each held-out
  episode's steps; the episode's prediction is the track of the highest mean probability over them, and an
  accuracy is the share of held-out episodes read right; chance is the most frequent track among them;
- 4a holds when in every seed the top layer's accuracy is above chance by SCENARIO_SE binomial standard errors
  of the tested episodes; does not hold when in no seed; inconclusive otherwise;
- 4b holds when in every seed the top layer reads more episodes right than layer 1 and than the raw frame;
  does not hold when in no seed;
- both are inconclusive when a layer of the network is dead in some seed (report/layers.py `alive`).
"""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from report import analysis, figures
from report.attention import action_modulation
from report.config import DT_S, REPORT_VARIANTS
from report.context import FAILS, HOLDS, OPEN, Claim, Context, mean_sd, overall, ratio_text, seed_comparison
from report.layers import dead_note, dead_runs, slower_layers
from report.cue_stage import cue_delay
from report.variants import line_variants
from train.evaluate import evaluate_model

MODEL_LABELS = {"copy_last": "copy-last-frame", "mtafa": "MT-AFA-PredNet",
                "mtafa_noaction": "MT-AFA-PredNet without action (N = 3)", "prednet": "PredNet (N = 1, no action)",
                "lstm": "LSTM", "lstm_action": "LSTM + action",
                "convlstm_action": "one-layer ConvLSTM + action (residual head)"}
SHUFFLE_SHIFT = 0.5
"""The shuffled-action control feeds each episode its own actions shifted in time by this fraction of its
length (circularly): real commands of the same drive, in distribution, at the wrong moments."""


# --- 1. prediction quality ------------------------------------------------------------------------
def prediction_quality(ctx: Context) -> Claim:
    claim = Claim(1, "Prediction quality", "Figures 3-4, Table 3: MT-AFA-PredNet predicts the next frame better "
                  "than a single-layer LSTM without the action.", uses="every model with the table1 preset "
                  "(MT-AFA-PredNet: 3 layers) at every seed")
    seeds, ev = ctx.cfg.seeds, ctx.evaluation["runs"]
    models = ["copy_last", "mtafa", "mtafa_noaction", "prednet", "lstm", "lstm_action", "convlstm_action"]

    def per_seed(model: str, track: str | None, metric: str) -> list[float]:
        out = []
        for s in seeds:
            entry = ev[ctx.run_name("mtafa" if model == "copy_last" else model, s)]
            tracks = entry["copy_last"] if model == "copy_last" else entry["tracks"]
            out.append(overall(tracks, metric) if track is None else tracks[track][metric])
        return out

    tracks = [t for t in REPORT_VARIANTS if t in ev[ctx.run_name("mtafa", seeds[0])]["tracks"]]
    claim.body += ["Every model is trained with MT-AFA-PredNet's direct pixel head but the one-layer action "
                   "ConvLSTM (convlstm_action, 48,336 parameters against 48,016), which gets the residual head "
                   "(report/config.py MODEL_HEADS): with the direct head it predicted the blank frame from its first "
                   "steps and never left it (validation MSE fixed at the blank frame's after 600 steps, at each of "
                   "3 seeds).", ""]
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
    for m in ("copy_last", "lstm_action", "mtafa_noaction", "prednet", "convlstm_action"):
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
    at_fork = np.flatnonzero(ep[keys.LABEL_AT_FORK][:len(tr.predicted_frames)])
    start = max(int(at_fork[0]) - 20, 0) if len(at_fork) else 0
    ks = [k for k in range(start, start + 120, 10) if k + 1 < len(tr.predicted_frames)] or [0]
    actual = ep[keys.IMAGE][[k + 1 for k in ks]].astype(float)  # frame k + 1, which step k predicts
    predicted = tr.predicted_frames[ks]
    png = figures.image_strip(ctx.figure_dir, "prediction_strip.png",
                              [("actual", actual), ("predicted", predicted), ("|error|", np.abs(actual - predicted))],
                              [(k + 1) * DT_S for k in ks],
                              f"episode {episode} ({track}), MT-AFA-PredNet seed {ctx.cfg.seeds[0]}: frame k+1 "
                              "and its prediction from frames <= k")
    return f"![actual vs predicted frames](figures/{png})\n"


# --- 4. scenario coding ---------------------------------------------------------------------------
SCENARIO_WARMUP = 50
"""Steps skipped at each episode's start (the state still fills from zero) before the probe reads it."""
SCENARIO_EVERY = 5
"""The probe reads every 5th step of an episode (0.1 s apart)."""
SCENARIO_SE = 3
"""Claim 4's "far above chance": above chance by this many binomial standard errors of the tested episodes."""


def episode_predictions(probabilities: np.ndarray, episode_of_row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, classes) per-step probabilities and each step's episode -> (the episodes, each one's prediction: the
    class of the highest mean probability over its steps)."""
    episodes = np.unique(episode_of_row)
    return episodes, np.array([int(probabilities[episode_of_row == e].mean(0).argmax()) for e in episodes])


def scenario_threshold(chance: float, episodes: int) -> float:
    """Chance + SCENARIO_SE binomial standard errors of `episodes` tested episodes."""
    return chance + SCENARIO_SE * float(np.sqrt(chance * (1 - chance) / max(episodes, 1)))


def scenario_verdicts(rows: list[dict]) -> list[tuple[str, str, str]]:
    """Claim 4's rules (this module's docstring) over the seeds' rows of per-episode accuracies."""
    above = [r["top"] > scenario_threshold(r["chance"], r["episodes"]) for r in rows]
    better = [r["top"] > max(r["bottom"], r["frame"]) for r in rows]
    return [("the top-layer state tells the track far above chance (counted per held-out episode)",
             HOLDS if all(above) else FAILS if not any(above) else OPEN,
             "top-layer accuracy over held-out episodes " + ", ".join(f"{r['top']:.3f}" for r in rows)
             + f" vs chance + {SCENARIO_SE} SE "
             + ", ".join(f"{scenario_threshold(r['chance'], r['episodes']):.3f}" for r in rows)
             + " (episodes tested per seed " + ", ".join(str(r["episodes"]) for r in rows) + ")"),
            ("... and better than the bottom layer and the raw frame (per held-out episode)",
             HOLDS if all(better) else FAILS if not any(better) else OPEN,
             f"top best in {sum(better)} of {len(rows)} seeds")]


def scenario_coding(ctx: Context) -> Claim:
    claim = Claim(4, "Scenario coding", "Section 4.5, Figure 21: the top-layer GU state tells which driving "
                  "scenario (here: which track) the robot is on.", uses="MT-AFA-PredNet table1 (3 layers) at every seed")
    names = list(ctx.dataset.variants)
    claim.body += ["A linear probe (multinomial logistic regression) is trained on the training episodes' states "
                   f"(every {SCENARIO_EVERY}th step after the first {SCENARIO_WARMUP}) and applied to the same steps "
                   "of each held-out episode; the episode's prediction is the track of the highest mean probability "
                   "over its steps. The steps of one drive are one state's history, not independent samples, so "
                   "the episode is what is counted: accuracy is the share of held-out episodes read right; chance "
                   "the most frequent track among them; \"far above chance\" is above chance by "
                   f"{SCENARIO_SE} binomial standard errors of the tested episodes. The per-step accuracy is shown "
                   "beside it (not judged).", "",
                   "| seed | episodes | chance | threshold | raw frame | layer 1 R_1 | top layer R_L | "
                   "per step: frame / layer 1 / top |", "|---|---:|---:|---:|---:|---:|---:|---|"]
    rows = []
    for s in ctx.cfg.seeds:
        name = ctx.run_name("mtafa", s)
        sets = {}
        for part, episodes in (("train", ctx.train_episodes(name)), ("test", ctx.val_episodes(name))):
            feats: dict[str, list] = {"frame": [], "bottom": [], "top": []}
            labels, owner = [], []
            for e, tr in zip(episodes, ctx.traces(name, episodes)):
                ks = np.arange(min(SCENARIO_WARMUP, len(tr.predicted_frames) // 2), len(tr.predicted_frames),
                               SCENARIO_EVERY)
                feats["frame"].append(ctx.dataset.episode(e)[keys.IMAGE][ks].reshape(len(ks), -1).astype(np.float32))
                feats["bottom"].append(tr.mixed[0][ks].reshape(len(ks), -1))
                feats["top"].append(tr.mixed[-1][ks].reshape(len(ks), -1))
                labels.append(np.full(len(ks), names.index(ctx.dataset.episode_variants[e])))
                owner.append(np.full(len(ks), e))
            sets[part] = ({k: np.concatenate(v) for k, v in feats.items()}, np.concatenate(labels), np.concatenate(owner))
            ctx.forget_traces()
        (train_x, train_y, _), (test_x, test_y, test_episode) = sets["train"], sets["test"]
        episodes = np.unique(test_episode)
        truth = np.array([names.index(ctx.dataset.episode_variants[e]) for e in episodes])
        chance = float(np.bincount(truth).max() / len(truth))
        row = {"seed": s, "chance": chance, "episodes": int(len(episodes)), "tested_steps": int(len(test_y))}
        for k in ("frame", "bottom", "top"):
            probabilities = analysis.probe_probabilities(train_x[k], train_y, test_x[k], len(names), seed=s)
            row[f"{k}_per_step"] = float((probabilities.argmax(1) == test_y).mean())
            row[k] = float((episode_predictions(probabilities, test_episode)[1] == truth).mean())
        rows.append(row)
        claim.body.append(f"| {s} | {row['episodes']} | {chance:.3f} | {scenario_threshold(chance, row['episodes']):.3f} | "
                          f"{row['frame']:.3f} | {row['bottom']:.3f} | {row['top']:.3f} | {row['frame_per_step']:.3f} / "
                          f"{row['bottom_per_step']:.3f} / {row['top_per_step']:.3f} |")
    claim.body.append("")
    dead = dead_runs(ctx, [ctx.run_name("mtafa", s) for s in ctx.cfg.seeds])
    claim.verdicts += [(statement, OPEN if dead else verdict, evidence + dead_note(dead))
                       for statement, verdict, evidence in scenario_verdicts(rows)]
    claim.numbers = {"probe": rows}
    return claim


# --- 6. ego-motion matters ------------------------------------------------------------------------
def ego_motion(ctx: Context) -> Claim:
    claim = Claim(6, "Ego-motion matters", "Section 3: at junctions only the action tells which way the "
                  "image will move, so the action must lower the error there.",
                  uses="every model with the table1 preset at every seed")
    ev = ctx.evaluation["runs"]
    seeds = ctx.cfg.seeds
    track = "junction"
    if track not in ev[ctx.run_name("mtafa", seeds[0])]["tracks"]:
        claim.body.append("No held-out junction episodes: nothing to compare.")
        claim.verdicts.append(("the action lowers the junction-frame error", OPEN, "no junction episodes"))
        return claim

    def junction(model: str) -> list[float]:
        return [ev[ctx.run_name(model, s)]["tracks"][track]["junction_mse_soft"] for s in seeds]

    def everywhere(model: str) -> list[float]:
        return [overall(ev[ctx.run_name(model, s)]["tracks"], "mse_soft") for s in seeds]

    shuffled = [shuffled_action_errors(ctx, ctx.run_name("mtafa", s)) for s in seeds]
    values = {"mtafa": junction("mtafa"), "mtafa, actions shuffled": [x["junction"] for x in shuffled],
              "mtafa_noaction": junction("mtafa_noaction"), "prednet": junction("prednet"),
              "lstm_action": junction("lstm_action"), "lstm": junction("lstm")}
    overall_values = {"mtafa": everywhere("mtafa"), "mtafa, actions shuffled": [x["all"] for x in shuffled],
                      "mtafa_noaction": everywhere("mtafa_noaction"), "prednet": everywhere("prednet"),
                      "lstm_action": everywhere("lstm_action"), "lstm": everywhere("lstm")}
    claim.body += ["Next-frame MSE x 1000 (mean ± sd over seeds) on the junction frames of the held-out junction-track "
                   "episodes and on every held-out frame. \"Actions shuffled\" is the same trained MT-AFA-PredNet fed "
                   f"each episode's own wheel commands shifted by {SHUFFLE_SHIFT:g} of its length: real commands, "
                   "at the wrong moments. The capacity-matched control is MT-AFA-PredNet's three units mixed "
                   "equally without the action (mtafa_noaction, 47,989 parameters against 48,016); PredNet has one "
                   "unit (a third of the parameters).", "",
                   "| model | junction frames | all frames | junction / all |", "|---|---:|---:|---:|"]
    for label, v in values.items():
        ratio = [a / b for a, b in zip(v, overall_values[label])]
        claim.body.append(f"| {label} | {mean_sd(v, 1000)} | {mean_sd(overall_values[label], 1000)} | "
                          f"{np.mean(ratio):.2f} |")
    claim.body.append("")
    pairs = (("MT-AFA-PredNet < the capacity-matched model without action", "mtafa", "mtafa_noaction"),
             ("MT-AFA-PredNet < PredNet without action (N = 1)", "mtafa", "prednet"),
             ("MT-AFA-PredNet < itself with shuffled actions", "mtafa", "mtafa, actions shuffled"),
             ("LSTM + action < LSTM", "lstm_action", "lstm"))
    for statement, a, b in pairs:
        ratios = [x / y for x, y in zip(values[a], values[b])]
        claim.verdicts.append((statement + " on junction frames", seed_comparison(ratios), f"ratio {ratio_text(ratios)}"))
    # The paper's reason for the action is the junction: its gain there should exceed its gain overall.
    at_junction = [x / y for x, y in zip(values["mtafa"], values["mtafa_noaction"])]
    at_all = [x / y for x, y in zip(overall_values["mtafa"], overall_values["mtafa_noaction"])]
    relative = [j / a for j, a in zip(at_junction, at_all)]
    claim.verdicts.append(("the action's gain is larger on junction frames than on all frames", seed_comparison(relative),
                           f"(junction ratio / all-frames ratio) against the capacity-matched model {ratio_text(relative)}; "
                           f"junction {ratio_text(at_junction)}, all frames {ratio_text(at_all)}"))
    claim.numbers = {"junction_mse": values, "all_mse": overall_values}
    return claim


def shuffled_action_errors(ctx: Context, name: str) -> dict[str, float]:
    """`evaluate_model`'s next-frame MSE of the run on its held-out episodes, on all frames and on junction
    frames, with every episode's actions shifted by SHUFFLE_SHIFT of its length."""
    scores = evaluate_model(_ShiftedActions(ctx.model(name)[0]), ctx.dataset, ctx.val_episodes(name), 0, 1)
    return {"all": scores["mse_soft"], "junction": scores["junction_mse_soft"]}


class _ShiftedActions(torch.nn.Module):
    """A predictor fed, instead of each sequence's actions, the same actions shifted in time (circularly)
    by SHUFFLE_SHIFT of the sequence: real commands at the wrong moments."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.inner = model

    def forward(self, frames: torch.Tensor, actions: torch.Tensor):
        return self.inner(frames, actions.roll(int(SHUFFLE_SHIFT * actions.shape[1]), dims=1))


CLAIMS = (prediction_quality, slower_layers, line_variants, scenario_coding, action_modulation, ego_motion,
          cue_delay)
