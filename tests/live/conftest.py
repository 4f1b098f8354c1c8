"""Fixtures for the live loop: a tiny trained checkpoint (a few steps on the shared tiny dataset)."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset, tmp_path_factory) -> Path:
    """mtafa after a few Adam steps at a high learning rate: its predictions differ from copy-last-frame, so
    scoring it tests more than the copy."""
    from train.config import TrainConfig
    from train.trainer import run

    out = tmp_path_factory.mktemp("live-ckpt") / "run"
    run(TrainConfig(data=tiny_dataset, out=out, steps=4, batch=2, window=4, lr=0.02, eval_every=4, log_every=0,
                    rerun="none", progress=False, threads=1))
    return out / "checkpoint.pt"
