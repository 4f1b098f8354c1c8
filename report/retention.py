"""Claim 7, the paper's title claim: does the state keep longer-term context, and do the slow upper layers
keep it longest?

After the car leaves the variant region, the four stadium tracks are the same line, so the frames carry
no trace of which one was driven. A linear probe (report/analysis.py `linear_probe`) is trained, at each
delay d after the exit, on the training episodes' states and tested on the held-out episodes' states at
the same d: every layer's whole recurrent state (each unit's output R^d_l and ConvLSTM cell), the raw
frame, and the LSTM baselines' hidden and cell state. The same on the junction track: which branch was
taken (the passing loop or the straight), d steps after the branches merged.

Retention of a source, per seed: the first probed d >= 0 at which its accuracy is no longer above chance
by two binomial standard errors of the tested drives (the last d + 1 when it never drops: "at least").
The rule, fixed here before any number: the claim holds when in every seed the top layer's retention is
longer than layer 1's and than the frame's; it does not hold when the mean over seeds is not longer than
either; inconclusive in between. A positive control was added after the first full report: the same
probe before the exit (IN_VIEW_DELAYS), where the context is in the frame; when the frame cannot be read
there in at least half the seeds, the probe lacks the power to say anything and the verdict is
inconclusive.
"""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from report import figures
from report.analysis import linear_probe, states_at
from report.config import DT_S, SECTION42_PRESET, STADIUM_VARIANTS, VARIANT_REGION_M
from report.context import FAILS, HOLDS, OPEN, Claim, Context

CONTEXT_TRACKS = ("base", *STADIUM_VARIANTS)
"""The classes of the variant probe: the base track is a variant too (its region is straight)."""
PROBE_DELAYS = (0, 5, 10, 20, 30, 50, 75, 100, 150, 200, 250, 300)
"""Steps after the exit at which the probe is trained and tested (0.02 s each; up to 6 s)."""
IN_VIEW_DELAYS = (-100, -50, -25)
"""The positive control, before the exit: the last half of the variant region, where the lines differ in the
frame, and the last 0.5 m of a merge, where the camera sees the other line join from one side or the other.
A probe that cannot read the context even there has no power to find it afterwards."""
TRAIN_SPREAD = 5
"""The probe at d trains on the training drives' states at d .. d + TRAIN_SPREAD - 1 (more samples of the
same memory); it is tested at d only."""
MERGES = ("merge_right", "merge_left")
LSTM_MODELS = ("lstm", "lstm_action")


def region_exit(pose: np.ndarray, region: tuple[float, float, float, float]) -> int | None:
    """The first step after the car's first pass through `region` (x0, x1, y0, y1); None if it never
    entered or never left it."""
    xy = pose[:, :2]
    inside = (xy[:, 0] >= region[0]) & (xy[:, 0] <= region[1]) & (xy[:, 1] >= region[2]) & (xy[:, 1] <= region[3])
    if not inside.any():
        return None
    first_in = int(np.flatnonzero(inside)[0])
    out = np.flatnonzero(~inside[first_in:])
    return first_in + int(out[0]) if len(out) else None


def merge_passes(episode: dict, junction_names: list[str], line_names: list[str]) -> list[tuple[int, int]]:
    """(first step after the merge zone, 1 if the car came down the passing loop else 0) for every merge the
    episode passes, from its labels: the branch is the line the car was on between the fork before it and
    the merge."""
    junction = episode[keys.LABEL_JUNCTION].astype(int)  # (T,) -1 off junctions
    line = episode[keys.LABEL_LINE].astype(int)  # (T,) index into line_names
    main = line_names.index("main")
    merges = {junction_names.index(m) for m in MERGES if m in junction_names}
    out, since_fork = [], 0
    for k in range(1, len(junction)):
        if junction[k - 1] in merges and junction[k] != junction[k - 1]:
            start = since_fork
            out.append((k, int((line[start:k] != main).any())))
            since_fork = k
        elif junction[k] >= 0 and junction[k] not in merges and junction[k - 1] < 0:
            since_fork = k  # entered a fork zone
    return out


def state_features(model: torch.nn.Module, episodes: list[dict], wanted: list[list[int]]) -> list[dict[str, np.ndarray]]:
    """Per episode b, its state after frame k for k in wanted[b] (`analysis.states_at`): per source name,
    (K_b, D) features."""
    read = states_at(model, episodes, wanted, _sources)
    return [{name: np.stack([r[name] for r in rows]) for name in rows[0]} for rows in read]


def _sources(state, b: int) -> dict[str, np.ndarray]:
    """Row b of a model state as named feature vectors: each layer's units and cells, or the LSTM's."""
    if hasattr(state, "unit_outputs"):  # PredNetState
        return {f"layer {l + 1}": torch.cat([u[b].flatten(), c[b].flatten()]).numpy()
                for l, (u, c) in enumerate(zip(state.unit_outputs, state.cells))}
    if hasattr(state, "hidden") and hasattr(state, "cell"):  # LSTMState (1, B, hidden)
        hidden = state.hidden[:, b] if state.hidden.dim() == 3 else state.hidden[b]
        cell = state.cell[:, b] if state.cell.dim() == 3 else state.cell[b]
        return {"state": torch.cat([hidden.flatten(), cell.flatten()]).numpy()}
    raise TypeError(f"no probe features for a {type(state).__name__}")


def probe_curves(train: dict[str, list[np.ndarray]], train_y: np.ndarray, test: dict[str, list[np.ndarray]],
                 test_y: np.ndarray, classes: int, seed: int, delays: int) -> dict[str, list[float]]:
    """train[source][i] is (delays * TRAIN_SPREAD, D) for training drive i, test[source][j] (delays, D)
    -> per source, the test accuracy at each delay."""
    curves = {}
    for source in train:
        acc = []
        for i in range(delays):
            x = np.concatenate([f[i * TRAIN_SPREAD:(i + 1) * TRAIN_SPREAD] for f in train[source]])
            y = np.repeat(train_y, TRAIN_SPREAD)
            xt = np.stack([f[i] for f in test[source]])
            acc.append(linear_probe(x.astype(np.float32), y, xt.astype(np.float32), test_y, classes, seed=seed))
        curves[source] = acc
    return curves


def threshold(chance: float, tested: int) -> float:
    """Chance + 2 binomial standard errors of `tested` drives."""
    return chance + 2 * float(np.sqrt(chance * (1 - chance) / max(tested, 1)))


def retention(curve: list[float], chance: float, tested: int, delays: list[int]) -> int:
    """The first probed delay d >= 0 whose accuracy is not above `threshold`; delays[-1] + 1 when the
    information never drops below it (the in-view delays d < 0 do not count)."""
    for d, a in zip(delays, curve):
        if d >= 0 and a <= threshold(chance, tested):
            return d
    return delays[-1] + 1


def probe_delays(ctx: Context) -> list[int]:
    return [*IN_VIEW_DELAYS, *(d for d in PROBE_DELAYS if d <= ctx.cfg.budget.probe_after_steps)]


def _drives(ctx: Context, episodes: list[int], kind: str) -> list[tuple[int, int, int]]:
    """(episode, start step, label) of every usable drive: the variant probe starts at the region's exit,
    the junction probe at each merge's."""
    need, before = probe_delays(ctx)[-1] + TRAIN_SPREAD, -IN_VIEW_DELAYS[0]
    out = []
    for e in episodes:
        ep = ctx.dataset.episode(e)
        if kind == "variant":
            k0 = region_exit(ep[keys.POSE], VARIANT_REGION_M)
            if k0 is not None and before <= k0 and k0 + need <= len(ep[keys.POSE]):
                out.append((e, k0, CONTEXT_TRACKS.index(ctx.dataset.episode_variants[e])))
        else:
            for k0, label in merge_passes(ep, list(ctx.dataset.vocab[keys.VOCAB_JUNCTION]),
                                          list(ctx.dataset.vocab[keys.VOCAB_LINE])):
                if before <= k0 and k0 + need <= len(ep[keys.POSE]):
                    out.append((e, k0, label))
    return out


def _features(ctx: Context, name: str, drives: list[tuple[int, int, int]], spread: int) -> dict[str, list[np.ndarray]]:
    model = ctx.model(name)[0]
    wanted = [[k0 + d + j for d in probe_delays(ctx) for j in range(spread)] for _, k0, _ in drives]
    episodes = [ctx.dataset.episode(e) for e, _, _ in drives]
    feats = state_features(model, episodes, wanted)
    out: dict[str, list[np.ndarray]] = {}
    for f, ep, ks in zip(feats, episodes, wanted):
        for source, v in f.items():
            out.setdefault(source, []).append(v)
        out.setdefault("frame", []).append(ep[keys.IMAGE][ks].reshape(len(ks), -1).astype(np.float32))
    return out


def probe_run(ctx: Context, name: str, seed: int, kind: str, lstm_names: dict[str, str]) -> dict | None:
    """One seed's probe on one model (and the LSTM baselines of the same seed): curves, chance, retention."""
    tracks = CONTEXT_TRACKS if kind == "variant" else ("junction",)
    train_eps = [e for e in ctx.train_episodes(name) if ctx.dataset.episode_variants[e] in tracks]
    test_eps = [e for e in ctx.val_episodes(name) if ctx.dataset.episode_variants[e] in tracks]
    train_d, test_d = _drives(ctx, train_eps, kind), _drives(ctx, test_eps, kind)
    classes = len(CONTEXT_TRACKS) if kind == "variant" else 2
    train_y = np.array([y for *_, y in train_d])
    test_y = np.array([y for *_, y in test_d])
    if len(test_d) < 2 or len(np.unique(train_y)) < 2:
        return None
    train = _features(ctx, name, train_d, TRAIN_SPREAD)
    test = _features(ctx, name, test_d, 1)
    for label, other in lstm_names.items():
        for source, v in _features(ctx, other, train_d, TRAIN_SPREAD).items():
            if source != "frame":
                train[label] = v
        for source, v in _features(ctx, other, test_d, 1).items():
            if source != "frame":
                test[label] = v
    delays = probe_delays(ctx)
    curves = probe_curves(train, train_y, test, test_y, classes, seed, len(delays))
    chance = float(np.bincount(test_y, minlength=classes).max() / len(test_y))
    in_view = [a for d, a in zip(delays, curves["frame"]) if d < 0]
    return {"curves": curves, "chance": chance, "tested": int(len(test_y)), "trained": int(len(train_y)),
            "retention": {s: retention(c, chance, len(test_y), delays) for s, c in curves.items()},
            "probe_reads": bool(max(in_view) > threshold(chance, len(test_y)))}


def context_retention(ctx: Context) -> Claim:
    claim = Claim(7, "Longer-term context (the title claim)", "Title, sections 3.2 and 5: the multiple "
                  "time-scales keep longer-term context; the slow upper layers hold what the robot went "
                  "through after the input has forgotten it.",
                  uses=f"MT-AFA-PredNet table1 (3 layers) and {SECTION42_PRESET} (2 layers), and the LSTM and LSTM + "
                       "action baselines, each at every seed")
    seeds = ctx.cfg.seeds
    lstm = {f"{MODEL_LABEL[m]}": m for m in LSTM_MODELS}
    delays = probe_delays(ctx)
    claim.body += [
        "A linear probe per delay d (multinomial logistic regression on standardised features, trained on the "
        f"training drives' states at d .. d + {TRAIN_SPREAD - 1}, tested on the held-out drives at d) reads, d "
        "steps (0.02 s each) after the car left the variant region, which of the four stadium tracks "
        f"({', '.join(CONTEXT_TRACKS)}) it had just driven; on the junction track, d steps after a merge, "
        "whether it came down the passing loop. The frames after the exit are the same line on every track. "
        "Sources: each layer's whole state (every unit's R^d_l and ConvLSTM cell), the raw frame, and the "
        "LSTM baselines' (h, c) of the same seed. Retention: the first d >= 0 at which the accuracy is no longer "
        "above chance + 2 binomial standard errors of the tested drives (\">\" when it never drops). The "
        f"delays d = {', '.join(map(str, IN_VIEW_DELAYS))} are the positive control, before the exit, while the "
        "context is still in view (the last half of the region; the last 0.5 m of the merge, where the other "
        "line joins from one side): when even the frame cannot be read there in most seeds, the probe has no "
        "power and the verdict is inconclusive.", ""]
    results: dict[str, dict] = {}
    for preset in ("table1", SECTION42_PRESET):
        for kind in ("variant", "junction"):
            per_seed = []
            for s in seeds:
                name = ctx.run_name("mtafa", s, preset)
                others = {label: ctx.run_name(m, s) for label, m in lstm.items()} if preset == "table1" else {}
                r = probe_run(ctx, name, s, kind, others)
                if r is not None:
                    per_seed.append({"seed": s, **r})
            results[f"{preset}/{kind}"] = {"per_seed": per_seed, "delays": delays}
    png = figures.retention_curves(ctx.figure_dir, "context_retention.png", results,
                                   [d * DT_S for d in delays])
    claim.body.append(f"![probe accuracy against time since the variant region and the merge](figures/{png})\n")
    for key, r in results.items():
        preset, kind = key.split("/")
        rows = r["per_seed"]
        what = "which track was just driven" if kind == "variant" else "which branch was taken"
        statement = f"{preset}: the top layer keeps {what} longer than layer 1 and than the frame ({kind} probe)"
        if not rows:
            claim.body.append(f"**{preset}, {kind} probe**: no drive has {delays[-1]} steps after the "
                              f"{'region' if kind == 'variant' else 'merge'}: nothing to probe.\n")
            claim.verdicts.append((statement, OPEN, "no drive long enough to probe"))
            continue
        sources = list(rows[0]["curves"])
        tested = ", ".join(str(x["tested"]) for x in rows)
        chances = ", ".join(f"{x['chance']:.2f}" for x in rows)
        claim.body += [f"**{preset} ({_layers(ctx, preset)} layers), {kind} probe**: accuracy at d steps, mean over "
                       f"{len(rows)} seeds (drives tested per seed: {tested}; chance {chances}), and retention "
                       "per seed:", "",
                       "| source | " + " | ".join(f"d={d}" for d in delays) + " | retention (steps) |",
                       "|---|" + "---:|" * (len(delays) + 1)]
        for source in sources:
            mean = np.mean([x["curves"][source] for x in rows], 0)
            ret = ", ".join(_ret_text(x["retention"][source], delays) for x in rows)
            claim.body.append(f"| {source} | " + " | ".join(f"{v:.2f}" for v in mean) + f" | {ret} |")
        claim.body.append("")
        top = f"layer {_layers(ctx, preset)}"
        verdict, evidence = retention_verdict(rows, top, delays)
        claim.verdicts.append((statement, verdict, evidence))
    claim.numbers = {"retention": results}
    return claim


MODEL_LABEL = {"lstm": "LSTM", "lstm_action": "LSTM + action"}


def retention_verdict(rows: list[dict], top: str, delays: list[int]) -> tuple[str, str]:
    """The rule of the module docstring over seeds."""
    tops = [x["retention"][top] for x in rows]
    bottoms = [x["retention"]["layer 1"] for x in rows]
    frames = [x["retention"]["frame"] for x in rows]
    longer = [t > b and t > f for t, b, f in zip(tops, bottoms, frames)]
    def text(values: list[int]) -> str:
        return ", ".join(_ret_text(v, delays) for v in values)

    evidence = f"retention (steps) per seed: top {text(tops)}; layer 1 {text(bottoms)}; frame {text(frames)}"
    reads = [x.get("probe_reads", True) for x in rows]
    evidence += f"; the frame read in view in {sum(reads)} of {len(rows)} seeds"
    if 2 * sum(reads) <= len(rows):
        return OPEN, evidence
    if all(longer):
        return HOLDS, evidence
    if np.mean(tops) <= np.mean(bottoms) or np.mean(tops) <= np.mean(frames):
        return FAILS, evidence
    return OPEN, evidence


def _ret_text(steps: int, delays: list[int]) -> str:
    return f">{delays[-1]}" if steps > delays[-1] else str(steps)


def _layers(ctx: Context, preset: str) -> int:
    return ctx.model(ctx.run_name("mtafa", ctx.cfg.seeds[0], preset))[0].config.num_layers
