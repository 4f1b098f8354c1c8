"""Claim 3, line variants (section 4.2): at the same places after the variant region, do the GU
representations of the variants differ, and most on the first layer?

Places are matched, not assumed: PLACES are points on the bottom straight after the region (the paper's
(0, 0.5) and every 0.2 s of driving after it); each held-out drive of a stadium track contributes its state
at its nearest pass of each place after it left the region, only if that pass is within MATCH_M of the
place and MATCH_DEG of the heading. The differences between two drives of different tracks are compared
with those between two drives of the same track (the within-variant baseline): per layer, the excess
(between - within) / mean size, and a permutation test of the track labels over the drives.

Rules, fixed here before any number (each for one network preset, over seeds):
- 3a "the variants' states differ more than drives of one variant do" holds when in every seed some
  layer's permutation p-value is below P_MAX; does not hold when in no seed;
- 3b "... most on the first layer" holds when in every seed layer 1 has the largest excess and its p is
  below P_MAX; does not hold when in every seed another layer has the largest excess or layer 1's p is
  not below P_MAX; inconclusive otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from collect import keys
from report import figures
from report.config import SECTION42_PRESET, VARIANT_REGION_M
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from report.retention import CONTEXT_TRACKS, region_exit
from report.analysis import states_at

VARIANT_POINT = (0.0, 0.5)
"""Where the paper compares the variants' representations (on the bottom straight, driving east)."""
PLACES = tuple((VARIANT_POINT[0] + 0.05 * j, VARIANT_POINT[1]) for j in range(5))
"""The paper's point and every 0.2 s after it at the cruising speed (0.25 m/s): 5 cm apart."""
HEADING_RAD = 0.0
MATCH_M = 0.02
MATCH_DEG = 15.0
P_MAX = 0.05
PERMUTATIONS = 2000


def matched_steps(pose: np.ndarray, exit_step: int) -> list[int] | None:
    """The step of the nearest pass of each place after `exit_step`, or None when a pass is farther than
    MATCH_M or off the heading by more than MATCH_DEG."""
    xy, yaw = pose[exit_step:, :2], pose[exit_step:, 2]
    out = []
    for place in PLACES:
        d = np.linalg.norm(xy - np.asarray(place), axis=1)
        k = int(np.argmin(d))
        off = abs(math.remainder(float(yaw[k]) - HEADING_RAD, 2 * math.pi))
        if d[k] > MATCH_M or math.degrees(off) > MATCH_DEG:
            return None
        out.append(exit_step + k)
    return out


def unit_states(model: torch.nn.Module, episodes: list[dict], wanted: list[list[int]]) -> list[list[np.ndarray]]:
    """Per episode, per layer, (K, N, C_l, h, w) GU outputs R^d_l after frame k for k in wanted[b]
    (Eq 9; `analysis.states_at`)."""
    n = model.config.num_units

    def units(state, b: int) -> list[np.ndarray]:
        return [u[b].view(n, -1, *u.shape[-2:]).numpy().copy() for u in state.unit_outputs]  # (N, C_l, h, w)

    read = states_at(model, episodes, wanted, units)
    return [[np.stack([r[l] for r in rows]) for l in range(len(rows[0]))] for rows in read]


def differences(states: list[list[np.ndarray]], labels: np.ndarray, seed: int) -> list[dict]:
    """Per layer: mean L1 distance between drives of different labels and of the same label (averaged
    over the places), the excess (between - within) / mean L1 size, and the permutation p-value of
    between - within under shuffled labels."""
    out = []
    gen = np.random.default_rng(seed)
    for l in range(len(states[0])):
        flat = np.stack([s[l].reshape(len(s[l]), -1) for s in states])  # (drives, K, D)
        size = float(np.abs(flat).sum(2).mean())
        dist = np.abs(flat[:, None] - flat[None]).sum(3).mean(2)  # (drives, drives)
        upper = np.triu_indices(len(flat), 1)

        def statistic(y: np.ndarray) -> tuple[float, float]:
            same = (y[:, None] == y[None])[upper]
            return float(dist[upper][~same].mean()), float(dist[upper][same].mean())

        between, within = statistic(labels)
        null = [np.subtract(*statistic(gen.permutation(labels))) for _ in range(PERMUTATIONS)]
        p = (1 + sum(v >= between - within for v in null)) / (1 + PERMUTATIONS)
        out.append({"between": between / size, "within": within / size, "excess": (between - within) / size,
                    "p": float(p)})
    return out


def _seed_rows(ctx: Context, preset: str, seed: int) -> tuple[dict | None, dict]:
    name = ctx.run_name("mtafa", seed, preset)
    drives, skipped = [], 0
    for e in ctx.val_episodes(name):
        if ctx.dataset.episode_variants[e] not in CONTEXT_TRACKS:
            continue
        pose = ctx.dataset.episode(e)[keys.POSE]
        k0 = region_exit(pose, VARIANT_REGION_M)
        steps = matched_steps(pose, k0) if k0 is not None else None
        if steps is None:
            skipped += 1
        else:
            drives.append((e, steps))
    labels = np.array([CONTEXT_TRACKS.index(ctx.dataset.episode_variants[e]) for e, _ in drives])
    info = {"drives": len(drives), "skipped": skipped, "tracks": int(len(np.unique(labels)))}
    if len(drives) < 3 or len(np.unique(labels)) < 2 or len(np.unique(labels)) == len(labels):
        return None, info
    states = unit_states(ctx.model(name)[0], [ctx.dataset.episode(e) for e, _ in drives], [s for _, s in drives])
    info["example"] = {"episodes": [e for e, _ in drives], "steps": [s for _, s in drives], "labels": labels.tolist(),
                       "states": states}
    counts = {k: v for k, v in info.items() if k != "example"}
    return {"seed": seed, "layers": differences(states, labels, seed), **counts}, info


def line_variants(ctx: Context) -> Claim:
    claim = Claim(3, "Line variants", "Figures 8-12: the variants' driven paths differ only in the region; "
                  "at the same place after it, the GU representations differ mostly on the first layer.",
                  uses=f"MT-AFA-PredNet {SECTION42_PRESET} (section 4.2's 2-layer network) and table1 (3 layers), "
                       "each at every seed")
    variants = [v for v in CONTEXT_TRACKS if v in ctx.dataset.variants]
    paths = {v: [ctx.dataset.episode(e)[keys.POSE][:, :2] for e in range(ctx.dataset.num_episodes)
                 if ctx.dataset.episode_variants[e] == v][:4] for v in variants}
    png = figures.trajectories(ctx.figure_dir, "variant_paths.png", paths, VARIANT_REGION_M, VARIANT_POINT)
    claim.body += [f"![driven paths of the variants](figures/{png})\n",
                   f"Places: {', '.join(f'({x:.2f}, {y:.2f})' for x, y in PLACES)} m, heading east, each drive's "
                   f"nearest pass after it left the region, used when within {MATCH_M * 100:g} cm and "
                   f"{MATCH_DEG:g} deg. States: every unit's R^d_l. Relative L1 distances (per layer, in units of "
                   "the mean L1 size of a state) between held-out drives of different tracks (between) and of the "
                   f"same track (within, the baseline); p: permutation test of the track labels ({PERMUTATIONS} "
                   "shuffles) on between - within.", ""]
    numbers = {}
    for preset in (SECTION42_PRESET, "table1"):
        rows = []
        for s in ctx.cfg.seeds:
            row, info = _seed_rows(ctx, preset, s)
            if row is None:
                claim.body.append(f"- {preset} seed {s}: {info['drives']} matched drives of {info['tracks']} tracks "
                                  f"({info['skipped']} without a matched pass): too few to compare.")
                continue
            rows.append(row)
            if s == ctx.cfg.seeds[0] and preset == SECTION42_PRESET:
                claim.body.append(_variant_states(ctx, preset, info["example"]))
        numbers[preset] = rows
        if not rows:
            claim.verdicts.append((f"{preset}: the variants' states differ more than drives of one variant do",
                                   OPEN, "no seed with matched drives"))
            continue
        layers = len(rows[0]["layers"])
        claim.body += [f"**{preset}** ({layers} layers): between / within / excess / p per layer:", "",
                       "| seed | drives (skipped) | " + " | ".join(f"layer {l + 1}" for l in range(layers)) + " |",
                       "|---|---:|" + "---:|" * layers]
        for r in rows:
            cells = [f"{x['between']:.3f} / {x['within']:.3f} / {x['excess']:+.3f} / {x['p']:.3f}" for x in r["layers"]]
            claim.body.append(f"| {r['seed']} | {r['drives']} ({r['skipped']}) | " + " | ".join(cells) + " |")
        claim.body.append("")
        differ = [any(x["p"] < P_MAX for x in r["layers"]) for r in rows]
        claim.verdicts.append((f"{preset}: at matched places after the region the variants' states differ more than "
                               "drives of one variant do", HOLDS if all(differ) else FAILS if not any(differ) else OPEN,
                               f"some layer p < {P_MAX} in {sum(differ)} of {len(rows)} seeds; smallest p per seed "
                               + ", ".join(f"{min(x['p'] for x in r['layers']):.3f}" for r in rows)))
        first = [int(np.argmax([x["excess"] for x in r["layers"]])) == 0 and r["layers"][0]["p"] < P_MAX for r in rows]
        other = [int(np.argmax([x["excess"] for x in r["layers"]])) != 0 or r["layers"][0]["p"] >= P_MAX for r in rows]
        mean_excess = np.mean([[x["excess"] for x in r["layers"]] for r in rows], 0)
        claim.verdicts.append((f"{preset}: ... and most on the first layer", HOLDS if all(first) else
                               FAILS if all(other) else OPEN,
                               f"layer 1 largest and significant in {sum(first)} of {len(rows)} seeds; mean excess "
                               "per layer " + " / ".join(f"{v:+.3f}" for v in mean_excess)))
    claim.numbers = {"variant_difference": numbers}
    return claim


def _variant_states(ctx: Context, preset: str, example: dict) -> str:
    """GU 1 of each layer at the places, for the first matched drive of each track."""
    rows, where = [], []
    states, labels = example["states"], example["labels"]
    for l in range(len(states[0])):
        for c, track in enumerate(CONTEXT_TRACKS):
            if c in labels:
                i = labels.index(c)
                rows.append((f"{track}\nlayer {l + 1}", states[i][l][:, 0].mean(1)))  # GU 1, channel mean (K, h, w)
                if l == 0:
                    where.append(f"{track}: episode {example['episodes'][i]}, steps {example['steps'][i][0]}.."
                                 f"{example['steps'][i][-1]}")
    name = ctx.run_name("mtafa", ctx.cfg.seeds[0], preset)
    png = figures.image_strip(ctx.figure_dir, "variant_states.png", rows, [j * 0.2 for j in range(len(PLACES))],
                              f"{name}: GU 1 of each layer at the matched places after the region (channel mean, "
                              "own scale)", vmax=None)
    return f"![GU states of the variants at the same place](figures/{png})\n\nDrives shown: {'; '.join(where)}.\n"
