"""The training loop: chunks of episodes from a dataset, Adam, clipping, validation on whole held-out
episodes, atomic checkpoints, resume.

Batches come from `train/streams.py` (`--sampling streams`, the default): every row walks through an
episode in consecutive chunks and the model's state is carried from chunk to chunk (truncated BPTT), so
what lasts longer than a chunk can be learned; `--sampling windows` draws independent windows, each
from the zero state. Validation runs whole held-out episodes from the zero state, as `linetracer-eval`
and the live loop do.

Deterministic on CPU for a fixed seed and thread count: the weights come from `torch.manual_seed`, the
batches from a numpy generator whose state the checkpoint keeps (with the streams' positions and the
carried state), so a resumed run draws the same batches as an uninterrupted one and reaches the same loss.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from collect import keys, open_dataset
from collect.dataset import Dataset
from model import PRESETS, ModelConfig, build_model, carry_state
from model.interface import detached, flatten_state, pixel_score, unflatten_state
from model.native import native_training
from train.checkpoint import CHECKPOINT_NAME, CheckpointError, load_checkpoint, save_checkpoint
from train.config import TrainConfig
from train.distributed import World, barrier, close_world, device_for, init_world, mean_over_ranks, shard, wrap
from train.activity import layer_activity
from train.internals import has_layers
from train.rerun_log import log_sequence, open_view
from train.streams import EpisodeStreams, StreamState
from train.allocator import keep_freed_memory
from train.threads import resolve_threads

log = logging.getLogger(__name__)

# Validation runs at most this many held-out episodes (spread over them), each up to MAX_VAL_FRAMES frames.
MAX_VAL_EPISODES = 16
MAX_VAL_FRAMES = 1000


class TrainingError(RuntimeError):
    """The run cannot go on (exploding or NaN loss); the message names the step and the checkpoint."""


@dataclass
class TrainResult:
    run_dir: Path
    checkpoint: Path
    step: int
    train_loss: float
    val_loss: float
    val_frame_mse: float
    seconds: float
    sequences_per_s: float


def model_config_for(cfg: TrainConfig, image_shape: tuple[int, int]) -> ModelConfig:
    """The model config a train config asks for, sized to the dataset's frames."""
    if cfg.preset not in PRESETS:
        raise ValueError(f"--preset must be one of {', '.join(PRESETS)}, got {cfg.preset!r}")
    base = PRESETS[cfg.preset]
    changes: dict = {"image_shape": tuple(image_shape)}
    if cfg.units:
        changes["num_units"] = cfg.units
    if cfg.head:
        changes["head"] = cfg.head
    if cfg.pixel_loss:
        changes["pixel_loss"] = cfg.pixel_loss
    if cfg.unit_norm_targets:
        changes["unit_norm_targets"] = cfg.unit_norm_targets == "on"
    if cfg.target_bias:
        changes["target_bias"] = cfg.target_bias == "with"
    if cfg.upper_targets:
        changes["detach_targets"] = cfg.upper_targets == "detached"
    if cfg.model == "prednet":
        changes.update(num_units=1, use_action=False)
    elif cfg.model in ("lstm", "mtafa_noaction"):
        changes["use_action"] = False
    return replace(base, **changes)


def frames_to_tensor(frames: np.ndarray) -> torch.Tensor:
    """(B, T, H, W) uint8 {0, 1} -> (B, T, 1, H, W) float32."""
    return torch.from_numpy(frames.astype(np.float32)).unsqueeze(2)


def _tensors(frames: np.ndarray, actions: np.ndarray, device: torch.device | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
    frames, actions = frames_to_tensor(frames), torch.from_numpy(np.ascontiguousarray(actions, dtype=np.float32))
    if device is not None and device.type != "cpu":
        frames, actions = frames.to(device), actions.to(device)
    return frames, actions


def _batch(windows, js, device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    return _tensors(*windows.batch(js), device)


@dataclass
class ValidationSet:
    """Held-out episodes for validation, grouped by length so that each group is one batch."""

    groups: list[tuple[torch.Tensor, torch.Tensor]]  # (B, T, 1, H, W) frames, (B, T, A) actions

    def __len__(self) -> int:
        return sum(len(frames) for frames, _ in self.groups)


def validation_set(dataset: Dataset, val_ids: np.ndarray, device: torch.device | None = None,
                   max_episodes: int = MAX_VAL_EPISODES, max_frames: int = MAX_VAL_FRAMES) -> ValidationSet:
    """Up to `max_episodes` of `val_ids` (evenly spread), each whole up to `max_frames` frames."""
    ids = np.asarray(val_ids, dtype=np.int64)
    if len(ids) > max_episodes:
        ids = ids[np.linspace(0, len(ids) - 1, max_episodes).round().astype(np.int64)]
    by_length: dict[int, list[int]] = {}
    for e in ids:
        length = min(int(dataset.episode_lengths[e]), max_frames)
        if length >= 2:
            by_length.setdefault(length, []).append(int(e))
    groups = []
    for length, episodes in sorted(by_length.items()):
        rows = dataset.episode_starts[episodes][:, None] + np.arange(length)  # (B, T)
        groups.append(_tensors(dataset.data[keys.IMAGE][rows], dataset.data[keys.ACTION][rows], device))
    return ValidationSet(groups)


@torch.no_grad()
def validate(model: torch.nn.Module, episodes: ValidationSet) -> tuple[float, float, list[float], tuple[float, float]]:
    """(mean loss, next-frame MSE on scored frames, per-layer mean error, the (lowest, highest) predicted pixel:
    equal for a model that predicts one value everywhere) over whole held-out episodes, each from the zero
    state."""
    if len(episodes) == 0:
        return math.nan, math.nan, [], (math.nan, math.nan)
    model.eval()
    losses, mses, layers, weights = [], [], [], []
    low, high = math.inf, -math.inf
    for frames, actions in episodes.groups:
        out = model(frames, actions)
        scored = out.predictions[:, 1:]
        losses.append(float(out.loss))
        mses.append(float(((scored - frames[:, 1:]) ** 2).mean()))
        layers.append(out.layer_errors[:, 1:].mean((0, 1)).tolist())
        weights.append(frames.shape[0] * (frames.shape[1] - 1))
        low, high = min(low, float(scored.min())), max(high, float(scored.max()))
    model.train()
    w = np.array(weights, dtype=np.float64) / sum(weights)
    return (float(np.dot(w, losses)), float(np.dot(w, mses)), np.average(np.array(layers), axis=0, weights=w).tolist(),
            (low, high))


def _payload(cfg, model, optimizer, rng, step, dataset, split, history, streams=None, carried=None) -> dict:
    return {
        "model_name": model.name,
        "model_config": model.config.to_dict(),
        "train_config": cfg.to_dict(),
        "dataset": {"path": str(cfg.data), "fingerprint": dataset.fingerprint(),
                    "image_shape": list(dataset.data[keys.IMAGE].shape[1:]),
                    "num_episodes": int(dataset.num_episodes)},
        "split": {"train": split[0].tolist(), "val": split[1].tolist()},
        "step": step,
        "model_state": model.state_dict(),
        "optimizer_state": optimizer.state_dict() if optimizer is not None else {},
        "rng": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()},
        "history": history,
        "streams": streams.state.to_dict() if streams is not None else None,
        "carried_state": [leaf.detach().cpu() for leaf in flatten_state(carried)[0]] if carried is not None else None,
    }


def _check_resumable(ckpt: dict, cfg: TrainConfig, dataset: Dataset, path: Path) -> None:
    old = TrainConfig.from_dict(ckpt["train_config"])
    diffs = old.differences(cfg)
    if diffs:
        raise CheckpointError(f"{path}: --resume with another config ({'; '.join(diffs)})")
    if ckpt["dataset"]["fingerprint"] != dataset.fingerprint():
        raise CheckpointError(f"{path}: --resume on another dataset (fingerprint differs from {cfg.data})")


# The validation sequence logged to Rerun with the GU representations: its first frames.
LOGGED_FRAMES = 48


class _Batches:
    """The training batches of a run: chunks of episode streams with the carried state (--sampling streams)
    or independent windows from the zero state (--sampling windows), the global batch drawn identically on
    every rank and sharded."""

    def __init__(self, cfg: TrainConfig, dataset: Dataset, train_ids: np.ndarray, rng: np.random.Generator,
                 world: World, model: torch.nn.Module, device: torch.device, ckpt: dict | None) -> None:
        self.world, self.model, self.device = world, model, device
        self.streams, self.windows, self.carried = None, None, None
        self.onset_weight = cfg.onset_weight
        if cfg.onset_weight and keys.MARK_ONSET not in dataset.data:
            raise ValueError(f"--onset-weight needs a store with marks (linetracer-collect --variants cue_delay); "
                             f"{cfg.data} has none")
        global_batch = cfg.batch * world.size
        if cfg.sampling == "streams":
            saved = ckpt.get("streams") if ckpt is not None else None
            self.streams = EpisodeStreams(dataset, train_ids, cfg.window, global_batch, rng,
                                          StreamState.from_dict(saved) if saved else None,
                                          stride=cfg.window - cfg.open_loop - 1)
            self.fresh = model.init_state(cfg.batch, device)
            self.carried = self.fresh
            if ckpt is not None and ckpt.get("carried_state"):
                spec = flatten_state(self.fresh)[1]  # the saved leaves have the fresh state's structure
                self.carried = unflatten_state([leaf.to(device) for leaf in ckpt["carried_state"]], spec)
        else:
            self.windows = dataset.windows(train_ids, length=cfg.window, stride=1)
            if len(self.windows) == 0:
                raise ValueError(f"--window {cfg.window} is longer than every training episode of {cfg.data}")
        self.rng, self.global_batch = rng, global_batch

    def next(self) -> tuple[torch.Tensor, torch.Tensor, object, torch.Tensor | None]:
        """(frames (B, T, 1, H, W), actions (B, T, A), the state to start from or None, where a mark enters the
        view (B, T, 1, H, W) bool with --onset-weight or None) of this rank."""
        if self.streams is None:
            js = self.rng.integers(0, len(self.windows), size=self.global_batch)
            return (*_batch(self.windows, shard(js, self.world), self.device), None, None)
        frames, actions, restart = self.streams.next()
        mine = shard(np.arange(self.global_batch), self.world)
        frames, actions = _tensors(frames[mine], actions[mine], self.device)
        onsets = (torch.from_numpy(self.streams.onset_pixels()[mine]).unsqueeze(2).to(self.device)
                  if self.onset_weight else None)
        restart = torch.from_numpy(restart[mine]).to(self.device)
        return frames, actions, carry_state(self.carried, self.fresh, restart), onsets


# The cosine schedule ends at this fraction of the peak learning rate.
FINAL_LR_FRACTION = 0.1


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of optimiser step `step` (0-based) of a run of cfg.steps."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    progress = min(step / max(cfg.steps - 1, 1), 1.0)
    return cfg.lr * (FINAL_LR_FRACTION + (1 - FINAL_LR_FRACTION) * 0.5 * (1 + math.cos(math.pi * progress)))


def _train_step(cfg: TrainConfig, trained: torch.nn.Module, optimizer, params, batches: _Batches,
                world: World, step: int) -> tuple[float, list[float]]:
    """One optimiser step; returns the loss and the per-layer mean errors, averaged over the ranks."""
    if optimizer is not None:
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(cfg, step)
    frames, actions, state, onsets = batches.next()
    forced = frames.shape[1] - cfg.open_loop  # teacher-forced frames
    tf_frames, tf_actions = frames[:, :forced], actions[:, :forced]
    out = trained(tf_frames, tf_actions) if state is None else trained(tf_frames, tf_actions, state)
    if state is not None:
        # Detached now: the state must not hold this step's graph (and its buffers) through the next forward.
        batches.carried = detached(out.state)
    loss = out.loss
    if cfg.open_loop:
        loss = _with_open_loop(batches.model, out, frames, actions, forced)
    if cfg.onset_weight:
        loss = loss + cfg.onset_weight * onset_term(out.predictions, tf_frames, onsets[:, :forced])
    # One reduction for the loss and the per-layer errors: every rank logs and checks the same.
    reported = mean_over_ranks(torch.cat([loss.detach()[None],
                                          out.layer_errors[:, 1:].detach().mean((0, 1))]), world)
    if optimizer is not None and math.isfinite(float(reported[0])) and float(reported[0]) <= cfg.max_loss:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimizer.step()
    return float(reported[0]), reported[1:].tolist()


def onset_term(predictions: torch.Tensor, frames: torch.Tensor, onsets: torch.Tensor) -> torch.Tensor:
    """The squared pixel error on the `onsets` pixels (B, T, C, H, W bool) of the scored frames (1..T-1),
    averaged over every scored pixel (the frame MSE's normaliser): --onset-weight's term."""
    squared = (predictions[:, 1:] - frames[:, 1:]) ** 2
    return (squared * onsets[:, 1:]).sum() / squared.numel()


def _with_open_loop(model: torch.nn.Module, out, frames: torch.Tensor, actions: torch.Tensor,
                    forced: int) -> torch.Tensor:
    """The chunk's loss with its frames from `forced` on predicted open loop: from the teacher-forced state
    (whose prediction is of frame forced - 1), the model is fed its own soft prediction of each frame with the
    true action and scored on the true next frame by model/interface.py `pixel_score` (the squared pixel error,
    or the cross-entropy for a model trained with it). The mean is over every scored frame of the chunk,
    teacher-forced and open-loop alike."""
    state, fed = out.state, out.state.prediction  # (B, C, H, W) the prediction of frame forced - 1
    scores = []
    for t in range(forced - 1, frames.shape[1] - 1):
        fed, state, _ = model.step(fed, actions[:, t], state)  # the prediction of frame t + 1
        scores.append(pixel_score(model.config.pixel_loss, fed, frames[:, t + 1]))
    scored = forced - 1
    return (out.loss * scored + torch.stack(scores).sum()) / (scored + len(scores))


def adam(params: list, lr: float) -> torch.optim.Adam:
    """Adam, fused into one kernel per step where torch has it for the device (CPU since torch 2.4): the
    per-parameter loop costs about 1 ms per step on a CPU core. The same update to float rounding."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, ValueError):  # torch without a fused Adam for this device
        return torch.optim.Adam(params, lr=lr)


def run(cfg: TrainConfig) -> TrainResult:
    """Train as `cfg` says; returns where the checkpoint is and the final losses. Under torchrun, every
    rank calls this (train/distributed.py)."""
    torch.set_num_threads(resolve_threads(cfg.threads))
    keep_freed_memory()
    world = init_world(cfg.device)
    try:
        with native_training(cfg.native):
            return _run(cfg, world, device_for(cfg.device, world))
    finally:
        close_world(world)


@dataclass
class _Run:
    """A run's pieces, fresh or restored from its checkpoint with --resume."""

    cfg: TrainConfig
    world: World
    dataset: Dataset
    ckpt_path: Path
    ckpt: dict | None
    model: torch.nn.Module
    params: list
    optimizer: torch.optim.Optimizer | None
    rng: np.random.Generator
    split: tuple[np.ndarray, np.ndarray]
    history: list[dict]
    step: int

    def save(self, batches: _Batches) -> None:
        if self.world.is_main:
            save_checkpoint(self.ckpt_path, _payload(self.cfg, self.model, self.optimizer, self.rng, self.step,
                                                     self.dataset, self.split, self.history, batches.streams,
                                                     batches.carried))


def _start(cfg: TrainConfig, world: World, device: torch.device) -> _Run:
    """Open the dataset, build the model and optimiser, and restore them from the checkpoint with --resume."""
    dataset = open_dataset(cfg.data)
    image_shape = tuple(int(s) for s in dataset.data[keys.IMAGE].shape[1:])
    ckpt_path = Path(cfg.out) / CHECKPOINT_NAME
    ckpt = None
    if cfg.resume:
        ckpt = load_checkpoint(ckpt_path)
        _check_resumable(ckpt, cfg, dataset, ckpt_path)
    elif ckpt_path.exists():
        raise CheckpointError(f"{ckpt_path}: a run is already there (use --resume to continue it, or another --out)")
    barrier(world)  # every rank has checked --out before rank 0 writes there

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model, model_config_for(cfg, image_shape)).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    run = _Run(cfg=cfg, world=world, dataset=dataset, ckpt_path=ckpt_path, ckpt=ckpt, model=model, params=params,
               optimizer=adam(params, cfg.lr) if params else None,
               rng=np.random.default_rng(cfg.seed), history=[], step=0,
               split=dataset.split(cfg.val_fraction, cfg.seed, by=cfg.split,
                                   val_variants=list(cfg.val_variants) if cfg.split == "variant" and cfg.val_variants
                                   else None))
    if ckpt is None and cfg.init_from:
        _warm_start(model, Path(cfg.init_from))
    if ckpt is not None:
        if tuple(ckpt["dataset"]["image_shape"]) != image_shape:
            raise CheckpointError(f"{ckpt_path}: checkpoint frames {ckpt['dataset']['image_shape']} != dataset {list(image_shape)}")
        model.load_state_dict(ckpt["model_state"])  # load_checkpoint maps it to the CPU; copied to `device`
        if run.optimizer is not None:
            run.optimizer.load_state_dict(ckpt["optimizer_state"])
        run.rng.bit_generator.state = ckpt["rng"]["numpy"]
        torch.set_rng_state(ckpt["rng"]["torch"])
        run.split = (np.asarray(ckpt["split"]["train"]), np.asarray(ckpt["split"]["val"]))
        run.history = list(ckpt["history"])
        run.step = int(ckpt["step"])
        log.info("resuming %s at step %d", ckpt_path, run.step)
    return run


def _warm_start(model: torch.nn.Module, source: Path) -> None:
    """--init-from: copy every parameter of the same name and shape from `source`'s checkpoint; a source with
    none in common is another model, a one-line error."""
    ckpt = load_checkpoint(source)
    own = model.state_dict()
    shared = {k: v for k, v in ckpt["model_state"].items() if k in own and own[k].shape == v.shape}
    if not shared:
        raise CheckpointError(f"{source}: --init-from shares no parameter with a {model.name} "
                              f"(it holds a {ckpt.get('model_name', 'model')})")
    own.update(shared)
    model.load_state_dict(own)
    left = sorted(set(own) - set(shared))
    log.info("warm start from %s: %d tensors copied%s", source, len(shared),
             f", {', '.join(left)} as a fresh model's" if left else "")


def _validation_entry(run: _Run, loss_value: float, val_set: ValidationSet, logger) -> dict:
    """Validate on the held-out episodes, log it, and return the history entry."""
    val_loss, val_mse, val_layers, (low, high) = validate(run.model, val_set)
    entry = {"step": run.step, "train_loss": loss_value, "val_loss": val_loss, "val_frame_mse": val_mse,
             "val_layer_errors": val_layers, "val_prediction_range": [low, high]}
    if low == high and run.step > 0 and run.world.is_main:
        # The direct head clamps to [0, 1] with no gradient outside it: a model whose every logit left that range
        # predicts one value for good (with PyTorch's bias start, 6 of 20 seeds did from their first step;
        # model/interface.py init_pixel_head, assets/model/RECIPE.md runs 34 and 46).
        log.warning("step %d: every held-out prediction is %.3g: the pixel head is saturated and no gradient reaches "
                    "it, so this run will not recover (another --seed or --head residual)",
                    run.step, low)
    if run.world.is_main and len(val_set) and has_layers(run.model):
        entry["val_activity"] = layer_activity(run.model, *val_set.groups[0])
        activity = entry["val_activity"]
        logger.log_activity(run.step, activity["temporal_std_ratio"], activity["constant_target_channels"])
    logger.log_validation_loss(run.step, val_loss, val_layers)
    return entry


def _run(cfg: TrainConfig, world: World, device: torch.device) -> TrainResult:
    run = _start(cfg, world, device)
    run_dir = Path(cfg.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    batches = _Batches(cfg, run.dataset, run.split[0], run.rng, world, run.model, device, run.ckpt)
    val_set = validation_set(run.dataset, run.split[1], device)
    # Only rank 0 records; the others open no sink.
    logger = open_view(cfg if world.is_main else replace(cfg, rerun="none"), run_dir, run.model,
                       resumed_at=run.step if run.ckpt is not None else None)
    val_sample = None
    if len(val_set) and world.is_main:  # one fixed validation sequence for the Rerun views
        frames, actions = val_set.groups[0]
        val_sample = frames[:1, :LOGGED_FRAMES], actions[:1, :LOGGED_FRAMES]
    trained = wrap(run.model, world, device)
    if run.ckpt is None:
        run.save(batches)
    t_start, cpu_start = time.perf_counter(), time.process_time()
    cpu_before = next((e["cpu_seconds"] for e in reversed(run.history) if "cpu_seconds" in e), 0.0)
    start_step = run.step
    loss_value = math.nan
    bar = tqdm(total=cfg.steps, initial=run.step, disable=not cfg.progress or not world.is_main,
               desc=f"train {cfg.model}", unit="step")
    try:
        while run.step < cfg.steps:
            loss_value, layer_errors = _train_step(cfg, trained, run.optimizer, run.params, batches, world, run.step)
            if not math.isfinite(loss_value) or loss_value > cfg.max_loss:
                raise TrainingError(
                    f"loss {loss_value:.4g} at step {run.step + 1} (limit {cfg.max_loss}); last good checkpoint: "
                    f"{run.ckpt_path} (step {run.history[-1]['step'] if run.history else 0})"
                )
            run.step += 1
            bar.update(1)
            logger.log_train_loss(run.step, loss_value, layer_errors)
            if run.step % cfg.eval_every == 0 or run.step == cfg.steps:
                run.history.append(_validation_entry(run, loss_value, val_set, logger))
                # This process's CPU time so far, added to the run's before a resume: the time to a validation
                # error, whatever else shared the machine (validations included).
                run.history[-1]["cpu_seconds"] = round(cpu_before + time.process_time() - cpu_start, 2)
                bar.set_postfix(train=f"{loss_value:.4f}", val=f"{run.history[-1]['val_loss']:.4f}")
                run.save(batches)
            if val_sample is not None and cfg.log_every and (run.step % cfg.log_every == 0 or run.step == cfg.steps):
                log_sequence(logger, run.step, run.model, *val_sample)
    finally:
        bar.close()
        logger.close()
    return _finish(run, run_dir, loss_value, time.perf_counter() - t_start, time.process_time() - cpu_start,
                   start_step)


def _finish(run: _Run, run_dir: Path, loss_value: float, seconds: float, cpu_seconds: float,
            start_step: int) -> TrainResult:
    """The result, and metrics.json on rank 0."""
    cfg, history = run.cfg, run.history
    last = history[-1] if history else {"train_loss": loss_value, "val_loss": math.nan, "val_frame_mse": math.nan}
    result = TrainResult(
        run_dir=run_dir, checkpoint=run.ckpt_path, step=run.step, train_loss=float(last["train_loss"]),
        val_loss=float(last["val_loss"]), val_frame_mse=float(last["val_frame_mse"]), seconds=seconds,
        sequences_per_s=(run.step - start_step) * cfg.batch * run.world.size / seconds if seconds > 0 else math.nan,
    )
    if not run.world.is_main:
        return result
    (run_dir / "metrics.json").write_text(json.dumps({
        "step": result.step, "train_loss": result.train_loss, "val_loss": result.val_loss,
        "val_frame_mse": result.val_frame_mse, "seconds": round(seconds, 2),
        # CPU time of this process (all its threads): what the run costs, whatever else shared the machine.
        "cpu_seconds": round(cpu_seconds, 2),
        "sequences_per_s": round(result.sequences_per_s, 2), "history": history,
    }, indent=1))
    return result
