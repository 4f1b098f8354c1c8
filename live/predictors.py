"""Which predictor runs online: a checkpoint, the shipped model, or the copy-last-frame baseline."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import torch

from live.config import LiveError
from model import ModelConfig, build_model
from train.checkpoint import CheckpointError
from train.checkpoint import load_model

SHIPPED_PACKAGE = "assets"
SHIPPED_CHECKPOINT = ("model", "checkpoint.pt")
NO_WEIGHTS_MODEL = "copy_last"


def shipped_checkpoint() -> Path:
    """The model shipped with the package (`assets/model/checkpoint.pt`); a one-line `LiveError` if absent."""
    path = Path(str(resources.files(SHIPPED_PACKAGE).joinpath(*SHIPPED_CHECKPOINT)))
    if not path.is_file():
        raise LiveError(f"no shipped model ({path} is missing): pass --checkpoint CKPT, or --model copy_last")
    return path


def load_checkpoint_model(path: Path) -> tuple[torch.nn.Module, dict]:
    """(model in eval mode, checkpoint payload); a bad file is a one-line `LiveError`."""
    try:
        return load_model(Path(path))
    except CheckpointError as err:
        raise LiveError(str(err)) from None
    except (KeyError, RuntimeError, ValueError) as err:  # a checkpoint of another model layout
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise LiveError(f"{path}: cannot build its model ({first})") from None


def resolve_model(checkpoint: Path | None, model_name: str,
                  image_shape: tuple[int, int]) -> tuple[torch.nn.Module, dict]:
    """The driving predictor and its checkpoint facts for metrics.json."""
    if checkpoint is None and model_name == NO_WEIGHTS_MODEL:
        model = build_model(NO_WEIGHTS_MODEL, ModelConfig(image_shape=tuple(image_shape)))
        return model.eval(), {"model": NO_WEIGHTS_MODEL, "checkpoint": None}
    if checkpoint is None and model_name:
        raise LiveError(f"--model {model_name} needs --checkpoint (only {NO_WEIGHTS_MODEL} has no weights)")
    path = Path(checkpoint) if checkpoint is not None else shipped_checkpoint()
    model, ckpt = load_checkpoint_model(path)
    if model_name and model_name != ckpt["model_name"]:
        raise LiveError(f"{path}: holds a {ckpt['model_name']} model, not --model {model_name}")
    check_image_shape(model, path, image_shape)
    return model, {"model": ckpt["model_name"], "checkpoint": str(path), "checkpoint_step": int(ckpt["step"]),
                   "trained_on": ckpt["dataset"]["fingerprint"], "model_config": ckpt["model_config"]}


def check_image_shape(model: torch.nn.Module, path: Path | str, image_shape: tuple[int, int]) -> None:
    if tuple(model.config.image_shape) != tuple(image_shape):
        raise LiveError(f"{path}: model frames {list(model.config.image_shape)} != camera frames {list(image_shape)}")
