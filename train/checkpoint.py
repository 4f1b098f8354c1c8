"""Self-describing checkpoints, written atomically, read back with one-line errors.

A checkpoint holds the model name and config, the train config, the dataset fingerprint and frame
size, the split, the step, the model and optimizer state, the RNG states (so `--resume` reproduces the
uninterrupted run), the loss history and the package versions.
"""

from __future__ import annotations

import os
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any

import torch

from model import ModelConfig, build_model

FORMAT = "linetracer.checkpoint"
VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, truncated, of another format or config."""


def package_versions() -> dict[str, str]:
    versions = {}
    for name in ("linetracer", "torch", "numpy", "zarr", "rerun-sdk", "pybullet", "gymnasium"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write `payload` to `path` atomically: a kill mid-write leaves the previous checkpoint intact."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save({"format": FORMAT, "version": VERSION, "versions": package_versions(), **payload}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint; anything unusable is a one-line `CheckpointError` naming the file."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt: {first})") from None
    except Exception as err:  # the unpickler raises its own types for foreign content
        raise CheckpointError(f"{path}: not a linetracer checkpoint ({type(err).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a linetracer checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r})")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')} (this linetracer reads {VERSION})")
    return payload


def load_model(path: Path) -> tuple[torch.nn.Module, dict]:
    """A model from a checkpoint, in eval mode, with the checkpoint payload."""
    ckpt = load_checkpoint(path)
    model = build_model(ckpt["model_name"], ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model_state"])
    model.eval()
    return model, ckpt
