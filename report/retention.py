"""Claim 7, the paper's title claim, read on the stadium variants: after the variant region, does the state
keep which track was just driven, beyond what the recent input still tells, and do the slow upper layers keep
it longest?

After the car leaves the variant region, the four stadium tracks are the same line. A linear probe
(report/analysis.py `linear_probe`) is trained, at each delay d after the exit, on the training episodes'
states at d .. d + TRAIN_SPREAD - 1 and tested on each held-out drive's state at d: every layer's whole
recurrent state (each unit's output R^d_l and ConvLSTM cell), the LSTM baselines' hidden and cell state, and
two inputs: the frame, and the recent input (the control): the last RECENT_STEPS frames and wheel commands.
The recent input is the control because the exit is not clean: the steering transient of the region's end
lingers in what the camera sees and what the controller commands (in the report before this rule the
one-frame probe read the track at 0.62-0.69 25 steps before the exit, where the camera already saw the
shared straight). A state that tells the track no better than the last RECENT_STEPS steps of input keeps
nothing of its own.

Rules, fixed here before any number. Each held-out drive is one sample (tested at one step per delay), and an
interval is the 95% t-interval of a mean over the tested drives of one seed (report/memory.py `t95`):
- a source reads the track at d when the interval of its correctness (1 right, 0 wrong) lies above chance
  (the share of the most frequent track among the tested drives);
- a state beats the recent input at d when the interval of its correctness minus the recent input's, drive
  by drive, lies above 0;
- retention, per seed: of a state, the largest d >= 0 at which it reads the track and beats the recent input;
  of an input (the frame, the recent input), the largest d >= 0 at which it reads the track; "none" when there
  is no such d (shorter than any delay);
- power control: the recent input reads the track at some delay before the exit (IN_VIEW_DELAYS, the context
  in view) in more than half the seeds; otherwise the verdict is inconclusive;
- "the top layer keeps which track was just driven longer than layer 1, beyond the recent input" is
  inconclusive when neither the top layer nor layer 1 has a retention in any seed (the states then tell
  nothing the recent input does not, and the probe cannot tell a memory from the input's own trace); it holds
  when in every seed the top layer's retention is longer than layer 1's; it does not hold when in no seed;
  inconclusive otherwise, and when a layer of the network is dead in some seed (report/layers.py `alive`).

The junction probe (which branch was taken, d steps after a merge) was removed: the held-out junction drives
give 8 merges per seed (4 drives, 2 merges each), and with 8 tested drives its threshold (chance + 2 binomial
standard errors: 0.97-1.06 in the committed report) could not be passed, so it could never say "holds".
"""

from __future__ import annotations

import numpy as np
import torch

from collect import keys
from report import figures
from report.analysis import probe_probabilities, states_at
from report.config import DT_S, SECTION42_PRESET, STADIUM_VARIANTS, VARIANT_REGION_M
from report.context import FAILS, HOLDS, OPEN, Claim, Context
from report.layers import dead_note, dead_runs
from report.memory import t95

CONTEXT_TRACKS = ("base", *STADIUM_VARIANTS)
"""The classes of the variant probe: the base track is a variant too (its region is straight)."""
PROBE_DELAYS = (0, 5, 10, 20, 30, 50, 75, 100, 150, 200, 250, 300)
"""Steps after the exit at which the probe is trained and tested (0.02 s each; up to 6 s)."""
IN_VIEW_DELAYS = (-100, -50, -25)
"""The power control, before the exit: the last half of the variant region, where the lines differ in the
frame. A probe that cannot read the track even there has no power to find it afterwards."""
TRAIN_SPREAD = 5
"""The probe at d trains on the training drives' states at d .. d + TRAIN_SPREAD - 1 (more samples of the
same memory); it is tested at d only."""
RECENT_STEPS = 25
"""The recent-input control reads the last 25 frames and wheel commands (0.5 s, 12 cm of driving): the
steering transient of the region's end, which one frame still showed 25 steps before the exit."""
RECENT = "recent input"
INPUTS = ("frame", RECENT)
"""The sources that are input, not state: their retention is against chance only."""
NONE = -1
"""The retention of a source that beats its reference at no delay d >= 0."""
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


def recent_input(episode: dict, ks: list[int]) -> np.ndarray:
    """The recent-input control at each step k of `ks`: frames and wheel commands k - RECENT_STEPS + 1 .. k (what
    the state after frame k has been fed over the last RECENT_STEPS steps), (len(ks), RECENT_STEPS (H W + A))."""
    frames, actions = episode[keys.IMAGE], episode[keys.ACTION]
    rows = []
    for k in ks:
        lo = k - RECENT_STEPS + 1
        if lo < 0:
            raise ValueError(f"the recent input at step {k} needs {RECENT_STEPS} steps before it")
        rows.append(np.concatenate([frames[lo:k + 1].reshape(-1), actions[lo:k + 1].reshape(-1)]))
    return np.stack(rows).astype(np.float32)


def probe_correct(train: dict[str, list[np.ndarray]], train_y: np.ndarray, test: dict[str, list[np.ndarray]],
                  test_y: np.ndarray, classes: int, seed: int, delays: int) -> dict[str, np.ndarray]:
    """train[source][i] is (delays * TRAIN_SPREAD, D) for training drive i, test[source][j] (delays, D)
    -> per source, (delays, tested drives) booleans: whether the probe at that delay read the drive right."""
    out = {}
    for source in train:
        right = []
        for i in range(delays):
            x = np.concatenate([f[i * TRAIN_SPREAD:(i + 1) * TRAIN_SPREAD] for f in train[source]])
            y = np.repeat(train_y, TRAIN_SPREAD)
            xt = np.stack([f[i] for f in test[source]])
            p = probe_probabilities(x.astype(np.float32), y, xt.astype(np.float32), classes, seed=seed)
            right.append(p.argmax(1) == test_y)
        out[source] = np.array(right)
    return out


def interval(values: np.ndarray) -> tuple[float, float]:
    """The 95% t-interval of the mean of `values` (one per drive); (nan, nan) for fewer than 2."""
    v = np.asarray(values, dtype=float)
    if len(v) < 2:
        return float("nan"), float("nan")
    half = t95(len(v) - 1) * float(v.std(ddof=1)) / float(np.sqrt(len(v)))
    return float(v.mean()) - half, float(v.mean()) + half


def reads(correct: np.ndarray, chance: float) -> bool:
    """The interval of the drives' correctness lies above chance."""
    return interval(correct)[0] > chance


def beats(correct: np.ndarray, control: np.ndarray) -> bool:
    """The interval of the drive-by-drive difference in correctness to the control lies above 0."""
    return interval(np.asarray(correct, float) - np.asarray(control, float))[0] > 0


def retention(correct: np.ndarray, chance: float, delays: list[int], control: np.ndarray | None = None) -> int:
    """(delays, drives) correctness -> the largest delay d >= 0 at which the source reads the track (and, given
    the control's correctness of the same shape, beats it); NONE when there is none. The in-view delays
    (d < 0) do not count."""
    kept = [d for i, d in enumerate(delays) if d >= 0 and reads(correct[i], chance)
            and (control is None or beats(correct[i], control[i]))]
    return max(kept, default=NONE)


def probe_delays(ctx: Context) -> list[int]:
    return [*IN_VIEW_DELAYS, *(d for d in PROBE_DELAYS if d <= ctx.cfg.budget.probe_after_steps)]


def _drives(ctx: Context, episodes: list[int]) -> list[tuple[int, int, int]]:
    """(episode, exit step, label) of every drive with the whole probe window around its region exit."""
    need, before = probe_delays(ctx)[-1] + TRAIN_SPREAD, -IN_VIEW_DELAYS[0] + RECENT_STEPS
    out = []
    for e in episodes:
        ep = ctx.dataset.episode(e)
        k0 = region_exit(ep[keys.POSE], VARIANT_REGION_M)
        if k0 is not None and before <= k0 and k0 + need <= len(ep[keys.POSE]):
            out.append((e, k0, CONTEXT_TRACKS.index(ctx.dataset.episode_variants[e])))
    return out


def _features(ctx: Context, name: str, drives: list[tuple[int, int, int]], spread: int,
              inputs: bool = True) -> dict[str, list[np.ndarray]]:
    """Per source, one (delays * spread, D) array per drive: the run's state sources, and the inputs."""
    model = ctx.model(name)[0]
    wanted = [[k0 + d + j for d in probe_delays(ctx) for j in range(spread)] for _, k0, _ in drives]
    episodes = [ctx.dataset.episode(e) for e, _, _ in drives]
    out: dict[str, list[np.ndarray]] = {}
    for f in state_features(model, episodes, wanted):
        for source, v in f.items():
            out.setdefault(source, []).append(v)
    if inputs:
        for ep, ks in zip(episodes, wanted):
            out.setdefault("frame", []).append(ep[keys.IMAGE][ks].reshape(len(ks), -1).astype(np.float32))
            out.setdefault(RECENT, []).append(recent_input(ep, ks))
    return out


def probe_run(ctx: Context, name: str, seed: int, lstm_names: dict[str, str]) -> dict | None:
    """One seed's probe on one model (and the LSTM baselines of the same seed): per source the drives'
    correctness and accuracy at each delay, chance, retention, and the power control."""
    train_eps = [e for e in ctx.train_episodes(name) if ctx.dataset.episode_variants[e] in CONTEXT_TRACKS]
    test_eps = [e for e in ctx.val_episodes(name) if ctx.dataset.episode_variants[e] in CONTEXT_TRACKS]
    train_d, test_d = _drives(ctx, train_eps), _drives(ctx, test_eps)
    train_y = np.array([y for *_, y in train_d])
    test_y = np.array([y for *_, y in test_d])
    if len(test_d) < 2 or len(np.unique(train_y)) < 2:
        return None
    train = _features(ctx, name, train_d, TRAIN_SPREAD)
    test = _features(ctx, name, test_d, 1)
    for label, other in lstm_names.items():
        (train[label],) = _features(ctx, other, train_d, TRAIN_SPREAD, inputs=False).values()
        (test[label],) = _features(ctx, other, test_d, 1, inputs=False).values()
    delays = probe_delays(ctx)
    correct = probe_correct(train, train_y, test, test_y, len(CONTEXT_TRACKS), seed, len(delays))
    chance = float(np.bincount(test_y, minlength=len(CONTEXT_TRACKS)).max() / len(test_y))
    return {"chance": chance, "tested": int(len(test_y)), "trained": int(len(train_y)),
            "correct": {s: c.astype(int).tolist() for s, c in correct.items()},
            "curves": {s: c.mean(1).tolist() for s, c in correct.items()},
            "retention": {s: retention(c, chance, delays, None if s in INPUTS else correct[RECENT])
                          for s, c in correct.items()},
            "reads_in_view": any(reads(c, chance) for d, c in zip(delays, correct[RECENT]) if d < 0)}


def context_retention(ctx: Context) -> Claim:
    claim = Claim(7, "Longer-term context (the title claim)", "Title, sections 3.2 and 5: the multiple "
                  "time-scales keep longer-term context; the slow upper layers hold what the robot went "
                  "through after the input has forgotten it.",
                  uses=f"MT-AFA-PredNet table1 (3 layers) and {SECTION42_PRESET} (2 layers), and the LSTM and LSTM + "
                       "action baselines, each at every seed")
    seeds = ctx.cfg.seeds
    lstm = {MODEL_LABEL[m]: m for m in LSTM_MODELS}
    delays = probe_delays(ctx)
    claim.body += [
        "A linear probe per delay d (multinomial logistic regression on standardised features, trained on the "
        f"training drives' states at d .. d + {TRAIN_SPREAD - 1}, tested on each held-out drive at d) reads, d "
        "steps (0.02 s each) after the car left the variant region, which of the four stadium tracks "
        f"({', '.join(CONTEXT_TRACKS)}) it had just driven. The frames after the exit are the same line on every "
        "track. Sources: each layer's whole state (every unit's R^d_l and ConvLSTM cell), the LSTM baselines' "
        f"(h, c) of the same seed, the frame, and the control, the recent input: the last {RECENT_STEPS} frames and "
        "wheel commands, which still carry the steering transient of the region's end. Each held-out drive is "
        "one sample; an interval is the 95% t-interval over them. Retention, per seed: the largest d >= 0 at "
        "which a state's accuracy interval lies above chance and the interval of its drive-by-drive difference "
        "to the recent input lies above 0 (for the inputs: above chance only); \"none\" when there is no such d. "
        f"The delays d = {', '.join(map(str, IN_VIEW_DELAYS))} are the power control, before the exit, while the "
        "track is in view: when the recent input cannot be read there in most seeds, the verdict is "
        "inconclusive. The junction probe (which branch was taken, after a merge) is gone: with 8 merges per "
        "held-out set (4 drives, 2 merges each) its threshold could not be passed, and the cue-delay experiment "
        "asks that question where remembering pays.", ""]
    results: dict[str, dict] = {}
    for preset in ("table1", SECTION42_PRESET):
        per_seed = []
        for s in seeds:
            name = ctx.run_name("mtafa", s, preset)
            others = {label: ctx.run_name(m, s) for label, m in lstm.items()} if preset == "table1" else {}
            r = probe_run(ctx, name, s, others)
            if r is not None:
                per_seed.append({"seed": s, **r})
        results[f"{preset}/variant"] = {"per_seed": per_seed, "delays": delays}
    png = figures.retention_curves(ctx.figure_dir, "context_retention.png", results, [d * DT_S for d in delays],
                                   dotted=INPUTS)
    claim.body.append(f"![probe accuracy against time since the variant region](figures/{png})\n")
    for key, r in results.items():
        preset = key.split("/")[0]
        rows = r["per_seed"]
        statement = (f"{preset}: the top layer keeps which track was just driven longer than layer 1, beyond the "
                     f"last {RECENT_STEPS} frames and commands (variant probe)")
        if not rows:
            claim.body.append(f"**{preset}, variant probe**: no drive has {delays[-1]} steps after the region: "
                              "nothing to probe.\n")
            claim.verdicts.append((statement, OPEN, "no drive long enough to probe"))
            continue
        tested = ", ".join(str(x["tested"]) for x in rows)
        chances = ", ".join(f"{x['chance']:.2f}" for x in rows)
        claim.body += [f"**{preset} ({_layers(ctx, preset)} layers), variant probe**: accuracy at d steps, mean over "
                       f"{len(rows)} seeds (drives tested per seed: {tested}; chance {chances}), and retention "
                       "per seed:", "",
                       "| source | " + " | ".join(f"d={d}" for d in delays) + " | retention (steps) |",
                       "|---|" + "---:|" * (len(delays) + 1)]
        for source in rows[0]["curves"]:
            mean = np.mean([x["curves"][source] for x in rows], 0)
            ret = ", ".join(_ret_text(x["retention"][source]) for x in rows)
            claim.body.append(f"| {source} | " + " | ".join(f"{v:.2f}" for v in mean) + f" | {ret} |")
        claim.body.append("")
        verdict, evidence = retention_verdict(rows, f"layer {_layers(ctx, preset)}")
        dead = dead_runs(ctx, [ctx.run_name("mtafa", x["seed"], preset) for x in rows])
        claim.verdicts.append((statement, OPEN if dead else verdict, evidence + dead_note(dead)))
    claim.numbers = {"retention": results}
    return claim


MODEL_LABEL = {"lstm": "LSTM", "lstm_action": "LSTM + action"}


def retention_verdict(rows: list[dict], top: str) -> tuple[str, str]:
    """The rule of the module docstring over seeds."""
    tops = [x["retention"][top] for x in rows]
    bottoms = [x["retention"]["layer 1"] for x in rows]
    recent = [x["retention"][RECENT] for x in rows]
    reads_in_view = [x["reads_in_view"] for x in rows]

    def text(values: list[int]) -> str:
        return ", ".join(_ret_text(v) for v in values)

    evidence = (f"retention (steps) per seed: top {text(tops)}; layer 1 {text(bottoms)}; the recent input "
                f"{text(recent)}; the recent input read in view in {sum(reads_in_view)} of {len(rows)} seeds")
    if 2 * sum(reads_in_view) <= len(rows):
        return OPEN, evidence + ": no power"
    if all(t == NONE for t in tops) and all(b == NONE for b in bottoms):
        return OPEN, evidence + "; neither layer beats the recent input at any delay"
    longer = [t > b for t, b in zip(tops, bottoms)]
    if all(longer):
        return HOLDS, evidence
    if not any(longer):
        return FAILS, evidence
    return OPEN, evidence


def _ret_text(steps: int) -> str:
    return "none" if steps == NONE else str(steps)


def _layers(ctx: Context, preset: str) -> int:
    return ctx.model(ctx.run_name("mtafa", ctx.cfg.seeds[0], preset))[0].config.num_layers
