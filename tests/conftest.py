"""Shared fixtures: a tiny dataset recorded once per test session (two variants, two episodes each)."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """base + junction, 2 episodes of 120 steps each, recorded with the real collector."""
    from collect import CollectConfig, run

    path = tmp_path_factory.mktemp("data") / "tiny.zarr"
    run(CollectConfig(out=str(path), variants="base,junction", episodes=2, steps=120, seed=0, progress=False))
    return path
