"""Claim 2, slower upper layers, and every layer's activity (so that no claim is read off a dead layer).

Rules, fixed here before any number:
- a layer is alive when its R_l moves, both absolutely (temporal std at least ALIVE_STD_MIN; layer 1 too,
  which the relative test cannot see) and relative to layer 1 (at least ALIVE_STD_RATIO of layer 1's), and
  fewer than half of its target channels are constant (train/activity.py); a claim about a network with a
  dead layer in some seed is inconclusive, whatever its numbers (claims 2, 3, 4, 5 and 7);
- 2a "the change falls from layer to layer" holds when it is monotone in every seed;
- 2b "the top layer changes least, and by more than with tau = 1": the top layer's change is the lowest in
  every seed, and its change relative to layer 1's is lower than the tau = 1 control's (`seed_comparison`
  over seeds); a top layer that is steadiest without slow time constants does not show the effect of tau;
- 2c "the top layer is slower with a larger tau": figures' top layer slower than table1's and table1's
  slower than tau1's, each a `seed_comparison` of the per-seed ratio; it does not hold when either
  comparison does not.
"""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from report import analysis, figures
from report.config import DT_S, SECTION42_PRESET, TAU_PRESETS
from report.context import FAILS, HOLDS, OPEN, Claim, Context, ratio_text, seed_comparison
from train.activity import layer_activity
from train.trainer import frames_to_tensor

ALIVE_STD_RATIO = 0.02
"""A layer whose R_l moves less than 2% of layer 1's is dead (the shipped model's old layer 3: 0.01%)."""
ALIVE_STD_MIN = 0.025
"""A layer whose R_l has a temporal std below this is dead, layer 1 included. In the committed full report
(docs/report/report.json, 18 runs) every layer moves by 0.047 or more (the quietest: mtafa_noaction seed 2's
layer 3; layer 1: 0.19-0.29) except two_layer seed 2's layer 1, 0.0165, ten times quieter than any other
layer 1; the floor sits between the two (their geometric mean, 0.028, rounded down), so that run's layer 1 is
dead and every other layer keeps a factor of 1.9 above it."""


def run_activity(ctx: Context, name: str) -> dict:
    """`layer_activity` of one run over its held-out episodes (their first analysis_steps, cut to the
    shortest), from the zero state; kept in `ctx.activity` (claim 2 measures, later claims look up)."""
    if name not in ctx.activity:
        episodes = [ctx.dataset.episode(e) for e in ctx.val_episodes(name)]
        n = min(min(len(ep[keys.IMAGE]) for ep in episodes), ctx.cfg.budget.analysis_steps)
        frames = frames_to_tensor(np.stack([ep[keys.IMAGE][:n] for ep in episodes]))  # (B, T, 1, H, W)
        actions = torch.from_numpy(np.stack([ep[keys.ACTION][:n] for ep in episodes]).astype(np.float32))  # (B, T, A)
        with torch.no_grad():
            ctx.activity[name] = layer_activity(ctx.model(name)[0], frames, actions)
    return ctx.activity[name]


def alive(activity: dict) -> list[bool]:
    """Per layer, the rule of the module docstring."""
    stds, ratios = activity["temporal_std"], activity["temporal_std_ratio"]
    constant = activity["constant_target_channels"]
    return [bool(v >= ALIVE_STD_MIN and r >= ALIVE_STD_RATIO and (c is None or c < 0.5))
            for v, r, c in zip(stds, ratios, constant)]


def dead_runs(ctx: Context, names: list[str]) -> list[str]:
    """The runs among `names` with a dead layer."""
    return [n for n in names if not all(alive(run_activity(ctx, n)))]


def dead_note(dead: list[str]) -> str:
    """The evidence's note on the runs a verdict could not read ("" when none)."""
    return f"; dead layers in {', '.join(dead)}: not readable" if dead else ""


def activity_table(ctx: Context, names: list[str]) -> tuple[list[str], dict[str, dict]]:
    """Markdown rows of every run's layer activity, and {run: activity}."""
    out = {name: run_activity(ctx, name) for name in names}
    layers = max(len(a["temporal_std"]) for a in out.values())
    rows = ["Layer activity over each run's held-out episodes (the first "
            f"{ctx.cfg.budget.analysis_steps} steps): temporal std of R_l / the same relative to layer 1's / share "
            "of the layer's target channels that are constant; a layer is dead below a std of "
            f"{ALIVE_STD_MIN:g} (layer 1 too), below {ALIVE_STD_RATIO:g} of layer 1's, or at half its channels "
            "constant:", "",
            "| run | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " | all alive |",
            "|---|" + "---:|" * layers + "---|"]
    for name, a in out.items():
        cells = []
        for l in range(layers):
            if l >= len(a["temporal_std"]):
                cells.append("")
                continue
            c = a["constant_target_channels"][l]
            cells.append(f"{a['temporal_std'][l]:.4f} / {a['temporal_std_ratio'][l]:.3f} / "
                         + ("-" if c is None else f"{c:.2f}"))
        rows.append(f"| {name} | " + " | ".join(cells) + f" | {'yes' if all(alive(a)) else '**no**'} |")
    rows.append("")
    return rows, out


def slower_layers(ctx: Context) -> Claim:
    claim = Claim(2, "Slower upper layers", "Figures 5-7: the representation of the upper layers changes "
                  "more slowly, the more so with a larger tau.",
                  uses="MT-AFA-PredNet table1, figures and tau1 (3 layers), each at every seed")
    seeds = ctx.cfg.seeds
    names = {p: [ctx.run_name("mtafa", s, p) for s in seeds] for p in TAU_PRESETS}
    mean = {}
    for name in [n for ns in names.values() for n in ns]:
        episodes = ctx.val_episodes(name)
        mean[name] = np.nanmean([analysis.layer_changes(tr) for tr in ctx.traces(name, episodes)], 0)  # (L,)
        ctx.forget_traces()
    table_names = [n for ns in names.values() for n in ns] + [ctx.run_name(m, s) for m in ("mtafa_noaction", "prednet")
                                                              for s in seeds]
    table_names += [ctx.run_name("mtafa", s, SECTION42_PRESET) for s in seeds]
    rows, activity = activity_table(ctx, table_names)
    claim.body += rows
    layers = len(next(iter(mean.values())))
    claim.body += ["Mean relative step-to-step change of R_l, sum_t |R_l(t) - R_l(t-1)|_1 / sum_t |R_l(t)|_1, "
                   "over each run's held-out episodes:", "",
                   "| run | taus | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |",
                   "|---|---|" + "---:|" * layers]
    for name, m in mean.items():
        taus = ctx.model(name)[0].config.taus
        claim.body.append(f"| {name} | {'/'.join(f'{t:g}' for t in taus)} | " + " | ".join(f"{v:.4f}" for v in m) + " |")
    claim.body.append("")

    def dead_in(preset: str) -> list[str]:
        return dead_runs(ctx, names[preset])

    table1 = [mean[n] for n in names["table1"]]
    dead = dead_in("table1")
    falling = [bool(np.all(np.diff(m) < 0)) for m in table1]
    verdict = OPEN if dead else HOLDS if all(falling) else FAILS if not any(falling) else OPEN
    claim.verdicts.append(("the change falls from layer to layer (Table 1 taus)", verdict,
                           f"monotone in {sum(falling)} of {len(seeds)} seeds" + dead_note(dead)))
    steadiest = [bool(m[-1] < m[:-1].min()) for m in table1]
    relative = [(a[-1] / a[0]) / (b[-1] / b[0]) for a, b in zip(table1, (mean[n] for n in names["tau1"]))]
    vs_tau1 = seed_comparison(relative)
    dead2 = dead + dead_in("tau1")
    if dead2:
        verdict = OPEN
    elif all(steadiest) and vs_tau1 == HOLDS:
        verdict = HOLDS
    elif not any(steadiest) or vs_tau1 == FAILS:
        verdict = FAILS
    else:
        verdict = OPEN
    tau1_steadiest = sum(bool(mean[n][-1] < mean[n][:-1].min()) for n in names["tau1"])
    claim.verdicts.append(("the top layer changes least (Figure 7's reading), and more so than with tau = 1",
                           verdict, f"steadiest in {sum(steadiest)} of {len(seeds)} seeds (tau1 control: "
                           f"{tau1_steadiest} of {len(seeds)}); top / layer-1 change against tau1's "
                           f"{ratio_text(relative)}" + dead_note(dead2)))
    top = {p: [mean[n][-1] for n in names[p]] for p in TAU_PRESETS}
    comparisons = {"figures < table1": [a / b for a, b in zip(top["figures"], top["table1"])],
                   "table1 < tau1": [a / b for a, b in zip(top["table1"], top["tau1"])]}
    outcomes = [seed_comparison(r) for r in comparisons.values()]
    dead3 = [n for p in TAU_PRESETS for n in dead_in(p)]
    verdict = OPEN if dead3 else HOLDS if all(o == HOLDS for o in outcomes) else FAILS if FAILS in outcomes else OPEN
    claim.verdicts.append(("the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)", verdict,
                           "; ".join(f"top-layer change {k}: {ratio_text(r)}" for k, r in comparisons.items())
                           + dead_note(dead3)))
    claim.numbers = {"layer_change": {k: v.tolist() for k, v in mean.items()}, "activity": activity}
    claim.body.append(_unit_images(ctx, names["table1"][0]))
    return claim


def _unit_images(ctx: Context, name: str) -> str:
    """The image the first GU of each layer generates along a drive (Figures 5-7)."""
    track, episode = ctx.example_episode(name, "base")
    tr = ctx.trace(name, episode)
    ks = list(range(0, len(tr.predicted_frames), max(len(tr.predicted_frames) // 12, 1)))[:12]
    frames = ctx.dataset.episode(episode)[keys.IMAGE][ks].astype(float)
    rows = [("frame", frames)]
    for l, images in enumerate(tr.unit_images):
        rows.append((f"layer {l + 1}\nGU 1", images[ks, 0].mean(1)))  # (K, h, w): channel mean
    png = figures.image_strip(ctx.figure_dir, "first_unit_images.png", rows, [k * DT_S for k in ks],
                              f"{name}, episode {episode} ({track}): image generated by the first GU of each layer "
                              "(channel mean above layer 1, each row on its own scale)", vmax=None)
    ctx.forget_traces()
    return f"![first GU images](figures/{png})\n"
