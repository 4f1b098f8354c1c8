"""`linetracer-eval`: score trained predictors and copy-last-frame on held-out episodes.

For every model: next-frame MSE and the paper's RMS (Eq 11), soft (probabilities) and binarised at
0.5; the same MSE restricted to junction frames (where only the action tells which way the image will
move) and to frames that change; and the MSE of k-step open-loop rollouts (predictions fed back, true
actions given) for k = 1..horizon. Every number carries the dataset and checkpoint it came from.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from collect import keys, open_dataset
from collect.dataset import Dataset
from commandline import run_command
from model import ModelConfig, batch_dims, build_model, concat_states, states_along
from train.activity import layer_activity
from train.internals import has_layers
from train.checkpoint import load_model
from train.scoring import ROLLOUT_FEEDS, FrameErrors, model_step, rollout
from train.threads import resolve_threads
from train.trainer import frames_to_tensor, validation_set

log = logging.getLogger(__name__)

# The comparisons the project's goals are stated in (issue 6): (numerator, denominator, metric, goal).
GOALS = (
    ("mtafa", "copy_last", "mse_soft", 0.4),
    ("mtafa", "lstm", "mse_soft", 0.8),
    ("mtafa", "prednet", "junction_mse_soft", 0.7),
)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate a checkpoint (and baselines) on held-out episodes of a dataset."""

    checkpoint: Path
    """The checkpoint to evaluate (RUN_DIR or RUN_DIR/checkpoint.pt); its held-out split is used."""
    data: str
    """Dataset to evaluate on: a path, or an fsspec URL."""
    out: Path
    """JSON output file; a markdown table is written next to it (same name, .md)."""
    baselines: tuple[Path, ...] = ()
    """More checkpoints to score the same way (e.g. lstm, lstm_action, prednet runs)."""
    episodes: str = "val"
    """val: the checkpoint's held-out episodes (needs the dataset it was trained on); all: every episode."""
    variants: str = ""
    """Comma-separated variants: score only those episodes (e.g. the built-in tracks of a mixed dataset);
    empty: all."""
    horizon: int = 25
    """Longest open-loop rollout, in steps (25 = 0.5 s)."""
    rollout_every: int = 25
    """Steps between rollout starts within an episode."""
    threads: int = 0
    """torch CPU threads; 0: automatic (train/threads.py)."""

    def __post_init__(self) -> None:
        if self.episodes not in ("val", "all"):
            raise ValueError(f"--episodes must be val or all, got {self.episodes!r}")
        if self.horizon < 1 or self.rollout_every < 1:
            raise ValueError(f"--horizon and --rollout-every must be >= 1, got {self.horizon}, {self.rollout_every}")
        if self.threads < 0:
            raise ValueError(f"--threads must be >= 0 (0: automatic), got {self.threads}")


EVAL_BATCH = 16
"""Episodes (of one length) evaluated as one batch; their rollouts run as one batch of EVAL_BATCH x starts rows."""


def rollout_starts(steps: int, horizon: int, every: int) -> list[int]:
    """The frames k where a rollout starts: every `every` steps from `every`, while k + horizon <= steps."""
    return list(range(every, steps - horizon + 1, every))


@torch.no_grad()
def _rollout_sums(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor, predictions: torch.Tensor,
                  starts: list[int], states: list, horizon: int) -> np.ndarray:
    """(feeds, horizon) squared-error sums of the rollouts from `states`, the states S(k) at the starts
    (`model.states_along`, whose `predictions` hold each start's first prediction), all in one batch
    (start-major: rows s * B + b)."""
    sums = np.zeros((len(ROLLOUT_FEEDS), horizon))
    if not starts:
        return sums
    state = concat_states(states, batch_dims(model))
    batch = frames.shape[0]
    index = torch.tensor(starts).repeat_interleave(batch)
    rows = torch.arange(batch).repeat(len(starts))
    predicted = predictions[rows, index]  # (n B, C, H, W): each start's prediction of frame k

    def squared(prediction: torch.Tensor, h: int) -> float:
        return float(((prediction - frames[rows, index + h]) ** 2).sum((1, 2, 3)).double().sum())

    step = model_step(model)
    for mode, feed in enumerate(ROLLOUT_FEEDS):
        sums[mode, 0] = squared(predicted, 0)
        ahead = rollout(step, predicted, state, [actions[rows, index + h] for h in range(horizon - 1)], feed)
        for h, p in enumerate(ahead, start=1):
            sums[mode, h] = squared(p, h)
    return sums


@torch.no_grad()
def rollout_errors(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor, horizon: int,
                   every: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Squared-error sums per horizon (soft, binary feedback) over rollouts of one episode.

    frames (T, 1, H, W), actions (T, A). At start k (`rollout_starts`) the model has seen frames 0..k-1 and
    predicts frame k (horizon 1); each further step feeds its own prediction back as the frame, with the true
    action (`train.scoring.rollout`). The states at the starts come from one pass over the episode, and every
    start's rollout runs in one batch (a step at batch 1 costs nearly as much as at 80: the time goes into
    many small operations).
    """
    starts = rollout_starts(frames.shape[0], horizon, every)
    predictions, states = states_along(model, frames[None], actions[None], starts)
    sums = _rollout_sums(model, frames[None], actions[None], predictions, starts, states, horizon)
    return sums[0], sums[1], len(starts)


@torch.no_grad()
def evaluate_model(model: torch.nn.Module, dataset: Dataset, episode_ids: list[int], horizon: int,
                   every: int) -> dict:
    """Every metric of one model over `episode_ids`; open-loop rollouts up to `horizon` (0: none, and
    `model` needs only `forward`). Episodes of one length run in one batch, their rollouts too."""
    everything, junction, changed = FrameErrors(), FrameErrors(), FrameErrors()
    per_variant: dict[str, FrameErrors] = {}
    rms = []
    flipped_sq = still_sq = 0.0  # squared error on the pixels that changed from the last frame, and on the rest
    roll, roll_starts = np.zeros((len(ROLLOUT_FEEDS), horizon)), 0
    pixels = int(np.prod(dataset.data[keys.IMAGE].shape[1:]))
    t0 = time.perf_counter()
    lengths = dataset.episode_lengths
    by_length: dict[int, list[int]] = {}
    for e in episode_ids:
        by_length.setdefault(int(lengths[int(e)]), []).append(int(e))
    batches = [(length, ids[i:i + EVAL_BATCH]) for length, ids in by_length.items() for i in range(0, len(ids), EVAL_BATCH)]
    for length, ids in batches:
        episodes = {e: dataset.episode(e) for e in ids}
        frames = frames_to_tensor(np.stack([episodes[e][keys.IMAGE] for e in ids]))  # (B, T, 1, H, W)
        actions = torch.from_numpy(np.stack([np.asarray(episodes[e][keys.ACTION], dtype=np.float32) for e in ids]))
        starts = rollout_starts(length, horizon, every) if horizon > 0 else []
        if horizon > 0:  # horizon 0: next-frame scores only (`model` needs only `forward`)
            predictions, states = states_along(model, frames, actions, starts)
            roll += _rollout_sums(model, frames, actions, predictions, starts, states, horizon)
            roll_starts += len(starts) * len(ids)
        else:
            predictions = model(frames, actions).predictions
        for row, e in enumerate(ids):
            ep = episodes[e]
            truth = frames[row, 1:, 0].numpy()  # (T-1, H, W) scored frames
            soft = predictions[row, 1:, 0].numpy()
            episode = FrameErrors()
            episode.add(soft, truth)
            everything.add(soft, truth)
            per_variant.setdefault(dataset.episode_variants[e], FrameErrors()).add(soft, truth)
            at_junction = ep[keys.LABEL_JUNCTION][1:] >= 0 if keys.LABEL_JUNCTION in ep else np.zeros(len(truth), bool)
            junction.add(soft, truth, at_junction)
            flipped = ep[keys.IMAGE][1:] != ep[keys.IMAGE][:-1]
            moved = flipped.any(axis=(1, 2))
            squared = (soft - truth) ** 2
            flipped_sq += float(squared[flipped].sum())
            still_sq += float(squared[~flipped].sum())
            changed.add(soft, truth, moved)
            # Eq 11: RMS = (1/T) sqrt(sum_t sum_pixels (i - i_hat)^2), per episode.
            rms.append((np.sqrt(episode.soft_sq) / len(truth), np.sqrt(episode.binary_sq) / len(truth)))
    roll_soft, roll_binary = roll
    activity = None
    if has_layers(model):
        # Over every held-out episode (grouped by length), the whole episode from the zero state.
        per_group = [(layer_activity(model, f, a), f.shape[0]) for f, a in
                     validation_set(dataset, np.asarray(episode_ids), max_episodes=len(episode_ids),
                                    max_frames=10**9).groups]
        activity = _mean_activity(per_group)
    seconds = time.perf_counter() - t0
    denom = max(roll_starts, 1) * pixels
    mse, jmse, cmse = everything.mse(), junction.mse(), changed.mse()
    rms_arr = np.array(rms)
    return {
        "mse_soft": mse[0], "mse_binary": mse[1],
        "rms_eq11_soft": float(rms_arr[:, 0].mean()), "rms_eq11_binary": float(rms_arr[:, 1].mean()),
        "junction_mse_soft": jmse[0], "junction_mse_binary": jmse[1],
        "changed_mse_soft": cmse[0], "changed_mse_binary": cmse[1],
        # mse_soft split by pixel (each part over every scored pixel, so the two sum to mse_soft): the pixels
        # that differ from the last frame (all of copy-last's error) and those that do not (a hedge's cost).
        "pixel_split_soft": {"changed": flipped_sq / max(everything.pixels, 1),
                             "unchanged": still_sq / max(everything.pixels, 1)},
        "per_variant_mse_soft": {k: v.mse()[0] for k, v in sorted(per_variant.items())},
        "rollout_mse_soft": (roll_soft / denom).tolist(), "rollout_mse_binary": (roll_binary / denom).tolist(),
        "activity": activity,
        "frames": {"scored": everything.pixels // pixels, "junction": junction.pixels // pixels,
                   "changed": changed.pixels // pixels,
                   "rollout_starts": roll_starts},
        "seconds": round(seconds, 2),
    }


def _mean_activity(per_group: list[tuple[dict, int]]) -> dict:
    """Episode-weighted mean of `layer_activity` results; a target channel counts as constant only if it is
    constant in every group."""
    weights = np.array([n for _, n in per_group], dtype=np.float64)
    stds = np.average([a["temporal_std"] for a, _ in per_group], axis=0, weights=weights)
    masks = [None if m is None else np.all([g["constant_channels"][l] for g, _ in per_group], axis=0)
             for l, m in enumerate(per_group[0][0]["constant_channels"])]
    return {"temporal_std": stds.tolist(), "temporal_std_ratio": (stds / stds[0]).tolist(),
            "constant_target_channels": [None if m is None else float(np.mean(m)) for m in masks],
            "constant_channels": [None if m is None else m.tolist() for m in masks]}


def activity_lines(report: dict) -> list[str]:
    """The per-layer activity table (PredNet-family models only)."""
    rows = [(label, m["activity"]) for label, m in report["models"].items() if m.get("activity")]
    if not rows:
        return []
    layers = len(rows[0][1]["temporal_std"])
    head = " | ".join(f"L{l + 1} std (/ L1)" for l in range(layers))
    const = " | ".join(f"L{l + 1} constant targets" for l in range(1, layers))
    lines = ["", "Layer activity over the held-out episodes (temporal std of R_l, Eq 10, and its ratio to layer 1's; "
             "fraction of target channels X_l, Eq 6, that never change):", "",
             f"| model | {head} | {const} |", "|---|" + "---:|" * (2 * layers - 1)]
    for label, a in rows:
        stds = " | ".join(f"{v:.4f} ({r:.3f})" for v, r in zip(a["temporal_std"], a["temporal_std_ratio"]))
        consts = " | ".join(f"{c:.2f}" for c in a["constant_target_channels"][1:])
        lines.append(f"| {label} | {stds} | {consts} |")
    return lines


def _label(name: str, taken: dict) -> str:
    label, k = name, 2
    while label in taken:
        label, k = f"{name}#{k}", k + 1
    return label


def markdown_table(report: dict) -> str:
    h = report["horizon"]
    lines = [
        f"Held-out episodes {report['episodes']} of `{report['dataset']['path']}` "
        f"(fingerprint `{report['dataset']['fingerprint'][:12]}`), {report['frames_scored']} scored frames.",
        "",
        f"| model | checkpoint | MSE | MSE (binary) | RMS Eq 11 | junction MSE | changed-frame MSE | rollout MSE k=1 / 5 / 10 / {h} |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for label, m in report["models"].items():
        r = m["rollout_mse_soft"]
        ks = [r[0], r[min(4, h - 1)], r[min(9, h - 1)], r[h - 1]]
        lines.append(
            f"| {label} | `{m['checkpoint']}` (step {m['checkpoint_step']}) | {m['mse_soft']:.5f} | {m['mse_binary']:.5f} | "
            f"{m['rms_eq11_soft']:.5f} | {m['junction_mse_soft']:.5f} | {m['changed_mse_soft']:.5f} | "
            + " / ".join(f"{v:.4f}" for v in ks) + " |"
        )
    lines += activity_lines(report)
    base = report["models"].get("copy_last", {}).get("mse_soft")
    if base:
        lines += ["", "Where the error lies: each model's MSE on the pixels that changed from the last frame and on "
                  "those that did not, as fractions of copy-last's MSE (all of which is on changed pixels):", "",
                  "| model | changed pixels | unchanged pixels |", "|---|---:|---:|"]
        for label, m in report["models"].items():
            split = m.get("pixel_split_soft")
            if split and label != "copy_last":
                lines.append(f"| {label} | {split['changed'] / base:.3f} | {split['unchanged'] / base:.3f} |")
    if report["goals"]:
        lines += ["", "| goal | ratio | target | met |", "|---|---:|---:|---|"]
        for g in report["goals"]:
            lines.append(f"| {g['metric']} {g['model']} / {g['baseline']} | {g['ratio']:.3f} | <= {g['target']} | "
                         f"{'yes' if g['met'] else 'no'} |")
    return "\n".join(lines) + "\n"


def run(cfg: EvalConfig) -> dict:
    torch.set_num_threads(resolve_threads(cfg.threads))
    dataset = open_dataset(cfg.data)
    main_model, main_ckpt = load_model(cfg.checkpoint)
    image_shape = list(dataset.data[keys.IMAGE].shape[1:])
    if list(main_model.config.image_shape) != image_shape:
        raise ValueError(f"{cfg.checkpoint}: model frames {list(main_model.config.image_shape)} != dataset frames {image_shape}")
    if cfg.episodes == "val":
        if main_ckpt["dataset"]["fingerprint"] != dataset.fingerprint():
            raise ValueError(f"{cfg.checkpoint}: trained on another dataset than {cfg.data}; its held-out split "
                             "does not apply (use --episodes all on a dataset it never saw)")
        episode_ids = [int(e) for e in main_ckpt["split"]["val"]]
        if not episode_ids:
            raise ValueError(f"{cfg.checkpoint}: the run held out no episodes (use --episodes all on another dataset)")
    else:
        episode_ids = list(range(dataset.num_episodes))
    if cfg.variants:
        wanted = [v.strip() for v in cfg.variants.split(",") if v.strip()]
        unknown = [v for v in wanted if v not in dataset.variants]
        if unknown:
            raise ValueError(f"--variants: {', '.join(unknown)} not in {cfg.data} (it has {', '.join(dataset.variants)})")
        episode_ids = [e for e in episode_ids if dataset.episode_variants[e] in wanted]
        if not episode_ids:
            raise ValueError(f"--variants {cfg.variants}: no {cfg.episodes} episodes of these variants")
    entries = [(cfg.checkpoint, main_model, main_ckpt)]
    for path in cfg.baselines:
        model, ckpt = load_model(path)
        if list(model.config.image_shape) != image_shape:
            raise ValueError(f"{path}: model frames {list(model.config.image_shape)} != dataset frames {image_shape}")
        entries.append((path, model, ckpt))
    models: dict[str, dict] = {}
    if not any(ckpt["model_name"] == "copy_last" for _, _, ckpt in entries):
        copy_last = build_model("copy_last", main_model.config)
        models["copy_last"] = {"checkpoint": "(none: no parameters)", "checkpoint_step": 0, "model": "copy_last",
                               **evaluate_model(copy_last, dataset, episode_ids, cfg.horizon, cfg.rollout_every)}
    for path, model, ckpt in entries:
        default_head = ModelConfig().head  # a checkpoint with another head is labelled with it
        label = _label(ckpt["model_name"] + ("" if model.config.head == default_head else f"[{model.config.head}]"),
                       models)
        log.info("evaluating %s (%s)", label, path)
        models[label] = {"checkpoint": str(path), "checkpoint_step": int(ckpt["step"]), "model": ckpt["model_name"],
                         "model_config": ckpt["model_config"], "trained_on": ckpt["dataset"]["fingerprint"],
                         **evaluate_model(model, dataset, episode_ids, cfg.horizon, cfg.rollout_every)}
    goals = []
    for num, den, metric, target in GOALS:
        if num in models and den in models:
            ratio = models[num][metric] / models[den][metric]
            goals.append({"model": num, "baseline": den, "metric": metric, "ratio": ratio, "target": target,
                          "met": bool(ratio <= target)})
    first = next(iter(models.values()))
    report = {
        "dataset": {"path": str(cfg.data), "fingerprint": dataset.fingerprint()},
        "episodes": episode_ids, "horizon": cfg.horizon, "frames_scored": first["frames"]["scored"],
        "models": models, "goals": goals,
    }
    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(markdown_table(report))
    return report


def main(argv: list[str] | None = None) -> int:
    return run_command("linetracer-eval", EvalConfig, argv, _evaluate)


def _evaluate(cfg: EvalConfig) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    report = run(cfg)
    print(markdown_table(report), end="")
    print(f"wrote {cfg.out} and {Path(cfg.out).with_suffix('.md')}")


if __name__ == "__main__":
    raise SystemExit(main())
