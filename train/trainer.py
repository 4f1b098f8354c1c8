"""The training loop: windows from a dataset, Adam, clipping, validation, atomic checkpoints, resume.

Deterministic on CPU for a fixed seed and thread count: the weights come from `torch.manual_seed`, the
batches from a numpy generator whose state the checkpoint keeps, so a resumed run draws the same
batches as an uninterrupted one and reaches the same loss.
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

from collect import open_dataset
from collect.dataset import Dataset
from model import PRESETS, ModelConfig, build_model
from train.checkpoint import CHECKPOINT_NAME, CheckpointError, load_checkpoint, save_checkpoint
from train.config import TrainConfig
from train.distributed import World, barrier, close_world, device_for, init_world, mean_over_ranks, shard, wrap
from train.rerun_log import TrainingLogger

log = logging.getLogger(__name__)

# Validation uses at most this many windows (every window-th start of the held-out episodes).
MAX_VAL_WINDOWS = 256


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
    if cfg.head:
        changes["head"] = cfg.head
    if cfg.pixel_loss:
        changes["pixel_loss"] = cfg.pixel_loss
    if cfg.model == "prednet":
        changes.update(num_units=1, use_action=False)
    elif cfg.model == "lstm":
        changes["use_action"] = False
    return replace(base, **changes)


def frames_to_tensor(frames: np.ndarray) -> torch.Tensor:
    """(B, T, H, W) uint8 {0, 1} -> (B, T, 1, H, W) float32."""
    return torch.from_numpy(frames.astype(np.float32)).unsqueeze(2)


def _batch(windows, js, device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    frames, actions = windows.batch(js)
    frames, actions = frames_to_tensor(frames), torch.from_numpy(np.ascontiguousarray(actions, dtype=np.float32))
    if device is not None and device.type != "cpu":
        frames, actions = frames.to(device), actions.to(device)
    return frames, actions


def validation_windows(dataset: Dataset, val_ids: np.ndarray, window: int):
    windows = dataset.windows(val_ids, length=window, stride=window)
    if len(windows) > MAX_VAL_WINDOWS:
        keep = np.linspace(0, len(windows) - 1, MAX_VAL_WINDOWS).round().astype(np.int64)
        windows.index = windows.index[keep]
        windows.starts = windows.starts[keep]
    return windows


@torch.no_grad()
def validate(model: torch.nn.Module, windows, batch: int = 64,
             device: torch.device | None = None) -> tuple[float, float, list[float]]:
    """(mean loss, next-frame MSE on scored frames, per-layer mean error) over the validation windows."""
    if len(windows) == 0:
        return math.nan, math.nan, []
    model.eval()
    losses, mses, layers, weights = [], [], [], []
    for lo in range(0, len(windows), batch):
        js = np.arange(lo, min(lo + batch, len(windows)))
        frames, actions = _batch(windows, js, device)
        out = model(frames, actions)
        losses.append(float(out.loss))
        mses.append(float(((out.predictions[:, 1:] - frames[:, 1:]) ** 2).mean()))
        layers.append(out.layer_errors[:, 1:].mean((0, 1)).tolist())
        weights.append(len(js))
    model.train()
    w = np.array(weights, dtype=np.float64) / sum(weights)
    return float(np.dot(w, losses)), float(np.dot(w, mses)), np.average(np.array(layers), axis=0, weights=w).tolist()


def _payload(cfg, model, optimizer, rng, step, dataset, split, history) -> dict:
    return {
        "model_name": model.name,
        "model_config": model.config.to_dict(),
        "train_config": cfg.to_dict(),
        "dataset": {"path": str(cfg.data), "fingerprint": dataset.fingerprint(),
                    "image_shape": list(dataset.data["observation.image"].shape[1:]),
                    "num_episodes": int(dataset.num_episodes)},
        "split": {"train": split[0].tolist(), "val": split[1].tolist()},
        "step": step,
        "model_state": model.state_dict(),
        "optimizer_state": optimizer.state_dict() if optimizer is not None else {},
        "rng": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()},
        "history": history,
    }


def _check_resumable(ckpt: dict, cfg: TrainConfig, dataset: Dataset, path: Path) -> None:
    old = TrainConfig.from_dict(ckpt["train_config"])
    diffs = old.differences(cfg)
    if diffs:
        raise CheckpointError(f"{path}: --resume with another config ({'; '.join(diffs)})")
    if ckpt["dataset"]["fingerprint"] != dataset.fingerprint():
        raise CheckpointError(f"{path}: --resume on another dataset (fingerprint differs from {cfg.data})")


def run(cfg: TrainConfig) -> TrainResult:
    """Train as `cfg` says; returns where the checkpoint is and the final losses. Under torchrun, every
    rank calls this (train/distributed.py)."""
    cfg.validate()
    torch.set_num_threads(cfg.threads)
    world = init_world(cfg.device)
    try:
        return _run(cfg, world, device_for(cfg.device, world))
    finally:
        close_world(world)


def _run(cfg: TrainConfig, world: World, device: torch.device) -> TrainResult:
    dataset = open_dataset(cfg.data)
    image_shape = tuple(int(s) for s in dataset.data["observation.image"].shape[1:])
    ckpt_path = Path(cfg.out) / CHECKPOINT_NAME
    ckpt = None
    if cfg.resume:
        ckpt = load_checkpoint(ckpt_path)
        _check_resumable(ckpt, cfg, dataset, ckpt_path)
    elif ckpt_path.exists():
        raise CheckpointError(f"{ckpt_path}: a run is already there (use --resume to continue it, or another --out)")
    barrier(world)  # every rank has checked --out before rank 0 writes there

    torch.manual_seed(cfg.seed)
    model_cfg = model_config_for(cfg, image_shape)
    model = build_model(cfg.model, model_cfg).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.lr) if params else None
    rng = np.random.default_rng(cfg.seed)
    split = dataset.split(cfg.val_fraction, cfg.seed, by=cfg.split,
                          val_variants=list(cfg.val_variants) if cfg.split == "variant" and cfg.val_variants else None)
    history: list[dict] = []
    step = 0
    if ckpt is not None:
        if tuple(ckpt["dataset"]["image_shape"]) != image_shape:
            raise CheckpointError(f"{ckpt_path}: checkpoint frames {ckpt['dataset']['image_shape']} != dataset {list(image_shape)}")
        model.load_state_dict(ckpt["model_state"])  # load_checkpoint maps it to the CPU; copied to `device`
        if optimizer is not None:
            optimizer.load_state_dict(ckpt["optimizer_state"])
        rng.bit_generator.state = ckpt["rng"]["numpy"]
        torch.set_rng_state(ckpt["rng"]["torch"])
        split = (np.asarray(ckpt["split"]["train"]), np.asarray(ckpt["split"]["val"]))
        history = list(ckpt["history"])
        step = int(ckpt["step"])
        log.info("resuming %s at step %d", ckpt_path, step)

    train_windows = dataset.windows(split[0], length=cfg.window, stride=1)
    if len(train_windows) == 0:
        raise ValueError(f"--window {cfg.window} is longer than every training episode of {cfg.data}")
    val_windows = validation_windows(dataset, split[1], cfg.window)
    run_dir = Path(cfg.out)
    run_dir.mkdir(parents=True, exist_ok=True)
    # Only rank 0 records; the others open no sink.
    logger = TrainingLogger.open(cfg if world.is_main else replace(cfg, rerun="none"), run_dir, model,
                                 resumed_at=step if ckpt is not None else None)
    val_sample = None
    if len(split[1]) and world.is_main:  # one fixed validation window for the Rerun views
        val_sample = _batch(val_windows, [0], device)
    trained = wrap(model, world, device)

    def checkpoint(at: int) -> None:
        if world.is_main:
            save_checkpoint(ckpt_path, _payload(cfg, model, optimizer, rng, at, dataset, split, history))

    if ckpt is None:
        checkpoint(0)
    t_start = time.perf_counter()
    start_step = step
    loss_value = math.nan
    bar = tqdm(total=cfg.steps, initial=step, disable=not cfg.progress or not world.is_main,
               desc=f"train {cfg.model}", unit="step")
    try:
        while step < cfg.steps:
            js = rng.integers(0, len(train_windows), size=cfg.batch * world.size)  # the global batch
            frames, actions = _batch(train_windows, shard(js, world), device)
            out = trained(frames, actions)
            # One reduction for the loss and the per-layer errors: every rank logs and checks the same.
            reported = mean_over_ranks(torch.cat([out.loss.detach()[None],
                                                  out.layer_errors[:, 1:].detach().mean((0, 1))]), world)
            loss_value = float(reported[0])
            if not math.isfinite(loss_value) or loss_value > cfg.max_loss:
                raise TrainingError(
                    f"loss {loss_value:.4g} at step {step + 1} (limit {cfg.max_loss}); "
                    f"last good checkpoint: {ckpt_path} (step {history[-1]['step'] if history else 0})"
                )
            if optimizer is not None:
                optimizer.zero_grad(set_to_none=True)
                out.loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                optimizer.step()
            step += 1
            bar.update(1)
            logger.log_train(step, loss_value, reported[1:].tolist())
            if step % cfg.eval_every == 0 or step == cfg.steps:
                val_loss, val_mse, val_layers = validate(model, val_windows, device=device)
                history.append({"step": step, "train_loss": loss_value, "val_loss": val_loss,
                                "val_frame_mse": val_mse, "val_layer_errors": val_layers})
                logger.log_validation(step, val_loss, val_layers)
                bar.set_postfix(train=f"{loss_value:.4f}", val=f"{val_loss:.4f}")
                checkpoint(step)
            if val_sample is not None and cfg.log_every and (step % cfg.log_every == 0 or step == cfg.steps):
                logger.log_sequence(step, model, *val_sample)
    finally:
        bar.close()
        logger.close()
    seconds = time.perf_counter() - t_start
    last = history[-1] if history else {"train_loss": loss_value, "val_loss": math.nan, "val_frame_mse": math.nan}
    result = TrainResult(
        run_dir=run_dir, checkpoint=ckpt_path, step=step, train_loss=float(last["train_loss"]),
        val_loss=float(last["val_loss"]), val_frame_mse=float(last["val_frame_mse"]), seconds=seconds,
        sequences_per_s=(step - start_step) * cfg.batch * world.size / seconds if seconds > 0 else math.nan,
    )
    if not world.is_main:
        return result
    (run_dir / "metrics.json").write_text(json.dumps({
        "step": result.step, "train_loss": result.train_loss, "val_loss": result.val_loss,
        "val_frame_mse": result.val_frame_mse, "seconds": round(seconds, 2),
        "sequences_per_s": round(result.sequences_per_s, 2), "history": history,
    }, indent=1))
    return result
