"""Claim 5, action modulation (section 3.3): do the generative units specialise by motor action?

A softmax of any linear function of the action gives the units different weights at left and right
turns, so the trained network's gap is read against two references on the same held-out drives: the same
architecture untrained (its initialisation at the run's seed), and a shuffled-turn reference (the trained
attention against the turn classes of another drive: the gap that finite, correlated data give when
attention and turn are unrelated). Whether the units generate different images at all is measured too:
per layer, the mean pairwise L1 difference between the units' generated images (Eq 7) in units of their
mean L1 size.

Rules, fixed here before any number:
- 5a holds when in every seed the trained network's largest left/right gap is at least GAP_MIN, at least
  REFERENCE_FACTOR times both references' and the layer's dominant unit switches between left and right;
  it does not hold when in no seed the gap exceeds both references;
- 5b holds when in every seed the units of the layer with the largest gap generate images that differ at
  least IMAGE_REFERENCE_FACTOR times as much as the same layer's units of the untrained network (the same
  architecture and seed): random filters already give the units different images, so only a difference
  beyond the untrained one is the units' specialisation; it does not hold when the mean over seeds of the
  trained / untrained ratio is <= 1 (training made the units no more different than chance made them);
- both are inconclusive when a layer of the network is dead in some seed (report/layers.py `alive`).
"""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from model import build_model
from report import analysis, figures
from report.config import DT_S
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from report.layers import dead_note, dead_runs

GAP_MIN = 0.1
REFERENCE_FACTOR = 2.0
IMAGE_REFERENCE_FACTOR = 2.0
"""5b's margin over the untrained network, the same factor 5a asks of the attention gap. The fixed threshold
it replaces (0.1 of the images' size) was passed by the untrained network itself (0.49-0.71 in the committed
report, at the layer judged)."""


def unit_image_difference(unit_images: list[np.ndarray]) -> list[float]:
    """Per layer, (T, N, C, h, w) images -> mean over t and unit pairs of |img_a - img_b|_1 / mean |img|_1."""
    out = []
    for images in unit_images:
        flat = images.reshape(*images.shape[:2], -1)  # (T, N, D)
        n = flat.shape[1]
        size = float(np.abs(flat).sum(2).mean())
        pairs = [np.abs(flat[:, a] - flat[:, b]).sum(1).mean() for a in range(n) for b in range(a + 1, n)]
        out.append(float(np.mean(pairs) / size) if pairs and size > 0 else float("nan"))
    return out


def _untrained(ctx: Context, name: str, seed: int) -> torch.nn.Module:
    model = ctx.model(name)[0]
    torch.manual_seed(seed)
    fresh = build_model(model.name, model.config)
    fresh.eval()
    return fresh


def _gaps(attention: np.ndarray, classes: np.ndarray) -> tuple[list[dict], dict]:
    by_turn = analysis.attention_by_class(attention, classes, analysis.TURN_CLASSES)
    return analysis.specialisation(by_turn), by_turn


def action_modulation(ctx: Context) -> Claim:
    claim = Claim(5, "Action modulation", "Section 3.3: the generative units specialise by motor action "
                  "through the attention (Eq 5).", uses="MT-AFA-PredNet table1 (3 layers) at every seed, and the "
                  "same network untrained")
    rows = []
    for s in ctx.cfg.seeds:
        name = ctx.run_name("mtafa", s)
        episodes = ctx.val_episodes(name)
        traces = ctx.traces(name, episodes)
        untrained = analysis.trace_batch(_untrained(ctx, name, s), [ctx.dataset.episode(e) for e in episodes],
                                         ctx.cfg.budget.analysis_steps)
        attention, classes, shuffled, branch, untrained_attention = [], [], [], [], []
        turns = [analysis.turn_classes(ctx.dataset.episode(e)[keys.ACTION][:len(tr.attention_stacked)])
                 for e, tr in zip(episodes, traces)]
        for i, (e, tr, ut) in enumerate(zip(episodes, traces, untrained)):
            ep = ctx.dataset.episode(e)
            n = len(tr.attention_stacked)
            other = turns[(i + 1) % len(turns)]  # another drive's turns, cut or padded to this one
            attention.append(tr.attention_stacked)
            untrained_attention.append(ut.attention_stacked)
            classes.append(turns[i])
            shuffled.append(analysis.pad_rows(other, n))
            fork = ep[keys.LABEL_AT_FORK][:n]
            branch.append(np.where(fork, ep[keys.LABEL_BRANCH_CHOICE][:n], -1))
        attention, classes = np.concatenate(attention), np.concatenate(classes)
        spec, by_turn = _gaps(attention, classes)
        spec_untrained, _ = _gaps(np.concatenate(untrained_attention), classes)
        spec_shuffled, _ = _gaps(attention, np.concatenate(shuffled))
        branches = tuple(ctx.dataset.vocab[keys.VOCAB_BRANCH])
        by_branch = analysis.attention_by_class(attention, np.concatenate(branch), branches)
        trained_diff = np.nanmean([unit_image_difference(tr.unit_images) for tr in traces], 0).tolist()
        untrained_diff = np.nanmean([unit_image_difference(tr.unit_images) for tr in untrained], 0).tolist()
        rows.append({"seed": s, "by_turn": by_turn, "by_branch": by_branch, "specialisation": spec,
                     "untrained": spec_untrained, "shuffled": spec_shuffled,
                     "image_difference": trained_diff, "image_difference_untrained": untrained_diff})
        if s == ctx.cfg.seeds[0]:
            claim.body.append(_attention_plot(ctx, name))
        ctx.forget_traces()
    first = rows[0]
    layers = len(first["specialisation"])
    claim.body += [f"Mean attention weight of each unit (seed {first['seed']}, held-out episodes), by turning "
                   f"direction of the wheel command (|right - left| / mean > {analysis.TURN_THRESHOLD}) and, at "
                   "forks, by the branch taken:", "",
                   "| class | steps | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |",
                   "|---|---:|" + "---|" * layers]
    for label, table in (("turn", first["by_turn"]), ("fork", first["by_branch"])):
        for cls, v in table.items():
            claim.body.append(f"| {label}: {cls} | {v['count']} | "
                              + " | ".join(" / ".join(f"{w:.2f}" for w in v["mean"][l]) for l in range(layers)) + " |")
    claim.body += ["", "Per seed and layer: largest left/right attention gap of the trained network / untrained / "
                   "shuffled-turn reference, and the units' image difference trained / untrained:", "",
                   "| seed | " + " | ".join(f"layer {l + 1} gap" for l in range(layers))
                   + " | " + " | ".join(f"layer {l + 1} images" for l in range(layers)) + " |",
                   "|---|" + "---:|" * (2 * layers)]
    for r in rows:
        gaps = [f"{a['max_gap']:.3f} / {b['max_gap']:.3f} / {c['max_gap']:.3f}"
                for a, b, c in zip(r["specialisation"], r["untrained"], r["shuffled"])]
        images = [f"{a:.3f} / {b:.3f}" for a, b in zip(r["image_difference"], r["image_difference_untrained"])]
        claim.body.append(f"| {r['seed']} | " + " | ".join(gaps) + " | " + " | ".join(images) + " |")
    claim.body.append("")
    verdict_a, evidence_a, best_layers = gap_verdict(rows)
    verdict_b, evidence_b = image_verdict(rows, best_layers)
    dead = dead_runs(ctx, [ctx.run_name("mtafa", s) for s in ctx.cfg.seeds])
    claim.verdicts += [("the units' attention separates left from right turns beyond an untrained network and a "
                        "shuffled-turn reference", OPEN if dead else verdict_a, evidence_a + dead_note(dead)),
                       (f"... and the units of that layer generate images {IMAGE_REFERENCE_FACTOR:g}x as different "
                        "as the untrained network's", OPEN if dead else verdict_b, evidence_b + dead_note(dead))]
    claim.numbers = {"attention": rows}
    return claim


def image_verdict(rows: list[dict], layers: list[int]) -> tuple[str, str]:
    """Rule 5b over seeds, at each seed's layer `layers[i]` (the one with the largest trained gap)."""
    trained = [r["image_difference"][l] for r, l in zip(rows, layers)]
    untrained = [r["image_difference_untrained"][l] for r, l in zip(rows, layers)]
    ratios = [a / b if b > 0 else float("nan") for a, b in zip(trained, untrained)]
    finite = [x for x in ratios if np.isfinite(x)]
    if ratios and all(np.isfinite(x) and x >= IMAGE_REFERENCE_FACTOR for x in ratios):
        verdict = HOLDS
    elif finite and float(np.mean(finite)) <= 1:
        verdict = FAILS
    else:
        verdict = OPEN
    return verdict, ("image difference trained / untrained per seed "
                     + ", ".join(f"{a:.3f} / {b:.3f} (layer {l + 1})" for a, b, l in zip(trained, untrained, layers))
                     + "; ratio " + ", ".join(f"{x:.2f}" for x in ratios))


def gap_verdict(rows: list[dict]) -> tuple[str, str, list[int]]:
    """Rule 5a over seeds; also, per seed, the layer with the trained network's largest gap."""
    ok, beyond, best_layers, parts = [], [], [], []
    for r in rows:
        if not r["specialisation"]:
            ok.append(False)
            beyond.append(False)
            best_layers.append(0)
            continue
        gaps = [x["max_gap"] for x in r["specialisation"]]
        l = int(np.argmax(gaps))
        reference = max(r["untrained"][l]["max_gap"], r["shuffled"][l]["max_gap"])
        best_layers.append(l)
        beyond.append(gaps[l] > reference)
        ok.append(gaps[l] >= GAP_MIN and gaps[l] >= REFERENCE_FACTOR * reference and r["specialisation"][l]["switches"])
        parts.append(f"layer {l + 1} {gaps[l]:.3f} vs {reference:.3f}")
    verdict = HOLDS if all(ok) else FAILS if not any(beyond) else OPEN
    return verdict, (f"in {sum(ok)} of {len(rows)} seeds; largest trained gap vs the larger reference: "
                     + ", ".join(parts)), best_layers


def _attention_plot(ctx: Context, name: str) -> str:
    track, e = ctx.example_episode(name, "junction")
    tr = ctx.trace(name, e)
    n = min(len(tr.attention_stacked), 500)
    actions = ctx.dataset.episode(e)[keys.ACTION][:n]
    png = figures.attention_timeline(ctx.figure_dir, "attention.png", np.arange(n) * DT_S, tr.attention_stacked[:n], actions,
                                     f"{name}, episode {e} ({track}): attention over the units (Eq 5) and the "
                                     "wheel commands")
    return f"![attention weights and wheel commands](figures/{png})\n"
