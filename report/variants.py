"""Claim 3, line variants (section 4.2): at the same places after the variant region, do the GU
representations of the variants differ, and most on the first layer?

Places are matched, not assumed: PLACES are points on the bottom straight after the region (the paper's
(0, 0.5) and every 0.2 s of driving after it); each held-out drive of a stadium track contributes its state
at its nearest pass of each place after it left the region, only if that pass is within MATCH_M of the
place and MATCH_DEG of the heading. The differences between two drives of different tracks are compared
with those between two drives of the same track (the within-variant baseline): per layer, the excess
(between - within) / mean size, and a permutation test of the track labels over the drives.

A positive control asks the same test where the answer must be yes: at CONTROL_X_M, places inside the region
(a quarter, half and three quarters of the way through it), where every variant's line has another heading
or curvature than the others', so the frames differ and so must the states. Each held-out drive contributes
its state at the first step of its first pass through the region at or past each place (driving west).

Rules, fixed here before any number (each for one network preset, over seeds):
- the control passes in a seed when some layer's permutation p-value inside the region is below P_MAX; a
  seed where it does not pass (or has too few drives) cannot say "does not hold": a test that finds no
  difference where the lines differ would find none after the region either; when it passes in no seed the
  claim is "not testable with these data" (inconclusive);
- 3a "the variants' states differ more than drives of one variant do" holds when in every seed some
  layer's permutation p-value after the region is below P_MAX; does not hold when in no seed and the
  control passed in every seed;
- 3b "... most on the first layer" holds when in every seed layer 1 has the largest excess and its p is
  below P_MAX; does not hold when in every seed another layer has the largest excess or layer 1's p is
  not below P_MAX, and the control passed in every seed; inconclusive otherwise;
- both are inconclusive when a layer of the network is dead in some seed (report/layers.py `alive`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from collect import keys
from report import figures
from report.config import SECTION42_PRESET, VARIANT_REGION_M
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from report.layers import dead_note, dead_runs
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
CONTROL_X_M = (-0.875, -1.25, -1.625)
"""The positive control's places inside the variant region (x from -0.5 to -2, driven west): robot/tracks.py
`_top_profile` at u = 0.25, 0.5, 0.75, where base runs straight, variant1 and variant2 bend opposite ways and
variant3 crosses the straight's line steeply or curves (no two variants alike in heading and curvature)."""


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


def region_steps(pose: np.ndarray, region: tuple[float, float, float, float]) -> list[int] | None:
    """The first step of the first pass through `region` at or past (x at or below) each CONTROL_X_M, or None
    when the drive never passes one of them inside it."""
    xy = pose[:, :2]
    inside = (xy[:, 0] >= region[0]) & (xy[:, 0] <= region[1]) & (xy[:, 1] >= region[2]) & (xy[:, 1] <= region[3])
    if not inside.any():
        return None
    first_in = int(np.flatnonzero(inside)[0])
    exit_step = region_exit(pose, region)
    end = len(pose) if exit_step is None else exit_step
    out = []
    for x in CONTROL_X_M:
        past = np.flatnonzero(xy[first_in:end, 0] <= x)
        if not len(past):
            return None
        out.append(first_in + int(past[0]))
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


def _comparable(labels: np.ndarray) -> bool:
    """Enough drives for the between / within comparison: 3 or more, of 2 or more tracks, one track twice."""
    return len(labels) >= 3 and 2 <= len(np.unique(labels)) < len(labels)


def _seed_rows(ctx: Context, preset: str, seed: int) -> tuple[dict | None, dict]:
    name = ctx.run_name("mtafa", seed, preset)
    drives, in_region, skipped = [], [], 0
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
        control = region_steps(pose, VARIANT_REGION_M)
        if control is not None:
            in_region.append((e, control))
    labels = np.array([CONTEXT_TRACKS.index(ctx.dataset.episode_variants[e]) for e, _ in drives])
    info = {"drives": len(drives), "skipped": skipped, "tracks": int(len(np.unique(labels))),
            "control_drives": len(in_region)}
    if not _comparable(labels):
        return None, info
    model = ctx.model(name)[0]
    states = unit_states(model, [ctx.dataset.episode(e) for e, _ in drives], [s for _, s in drives])
    control_labels = np.array([CONTEXT_TRACKS.index(ctx.dataset.episode_variants[e]) for e, _ in in_region])
    control = None
    if _comparable(control_labels):
        control_states = unit_states(model, [ctx.dataset.episode(e) for e, _ in in_region], [s for _, s in in_region])
        control = differences(control_states, control_labels, seed)
    info["example"] = {"episodes": [e for e, _ in drives], "steps": [s for _, s in drives], "labels": labels.tolist(),
                       "states": states}
    counts = {k: v for k, v in info.items() if k != "example"}
    return {"seed": seed, "layers": differences(states, labels, seed), "control": control, **counts}, info


def control_passed(row: dict) -> bool:
    """The positive control of one seed: some layer's states differ inside the region (p below P_MAX)."""
    return bool(row.get("control")) and any(x["p"] < P_MAX for x in row["control"])


def variant_verdicts(rows: list[dict], preset: str) -> list[tuple[str, str, str]]:
    """Rules 3a and 3b (the module docstring) over the seeds' rows of one preset."""
    statements = (f"{preset}: at matched places after the region the variants' states differ more than drives of "
                  "one variant do", f"{preset}: ... and most on the first layer")
    if not rows:
        return [(statement, OPEN, "no seed with matched drives") for statement in statements]
    passed = [control_passed(r) for r in rows]
    controlled = all(passed)
    label = "" if any(passed) else "not testable with these data: "
    control = (f"; the in-region control passed in {sum(passed)} of {len(rows)} seeds (smallest p per seed "
               + ", ".join(f"{min(x['p'] for x in r['control']):.3f}" if r.get("control") else "n/a" for r in rows)
               + ")")
    differ = [any(x["p"] < P_MAX for x in r["layers"]) for r in rows]
    verdict_a = HOLDS if all(differ) else FAILS if not any(differ) and controlled else OPEN
    first = [int(np.argmax([x["excess"] for x in r["layers"]])) == 0 and r["layers"][0]["p"] < P_MAX for r in rows]
    other = [int(np.argmax([x["excess"] for x in r["layers"]])) != 0 or r["layers"][0]["p"] >= P_MAX for r in rows]
    verdict_b = HOLDS if all(first) else FAILS if all(other) and controlled else OPEN
    mean_excess = np.mean([[x["excess"] for x in r["layers"]] for r in rows], 0)
    return [(statements[0], verdict_a, (label if verdict_a == OPEN else "")
             + f"some layer p < {P_MAX} in {sum(differ)} of {len(rows)} seeds; smallest p per seed "
             + ", ".join(f"{min(x['p'] for x in r['layers']):.3f}" for r in rows) + control),
            (statements[1], verdict_b, (label if verdict_b == OPEN else "")
             + f"layer 1 largest and significant in {sum(first)} of {len(rows)} seeds; mean excess per layer "
             + " / ".join(f"{v:+.3f}" for v in mean_excess) + control)]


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
                   "shuffles) on between - within. Positive control: the same test at x = "
                   f"{', '.join(f'{x:g}' for x in CONTROL_X_M)} m inside the region (each drive's first step there), "
                   "where the variants' lines differ: a seed whose states do not differ there cannot say \"does not "
                   "hold\".", ""]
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
            claim.verdicts += variant_verdicts(rows, preset)
            continue
        layers = len(rows[0]["layers"])
        claim.body += [f"**{preset}** ({layers} layers): between / within / excess / p per layer, after the region "
                       "and (the control) inside it:", "",
                       "| seed | drives (skipped) | " + " | ".join(f"layer {l + 1}" for l in range(layers))
                       + " | control drives | " + " | ".join(f"control layer {l + 1}" for l in range(layers)) + " |",
                       "|---|---:|" + "---:|" * (2 * layers + 1)]
        for r in rows:
            cells = [_cell(x) for x in r["layers"]]
            control = [_cell(x) for x in r["control"]] if r["control"] else ["n/a"] * layers
            claim.body.append(f"| {r['seed']} | {r['drives']} ({r['skipped']}) | " + " | ".join(cells)
                              + f" | {r['control_drives']} | " + " | ".join(control) + " |")
        claim.body.append("")
        dead = dead_runs(ctx, [ctx.run_name("mtafa", r["seed"], preset) for r in rows])
        claim.verdicts += [(statement, OPEN if dead else verdict, evidence + dead_note(dead))
                           for statement, verdict, evidence in variant_verdicts(rows, preset)]
    claim.numbers = {"variant_difference": numbers}
    return claim


def _cell(x: dict) -> str:
    return f"{x['between']:.3f} / {x['within']:.3f} / {x['excess']:+.3f} / {x['p']:.3f}"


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
