"""Fixtures for model tests: random sequences in the dataset's alignment, and the default config."""

import pytest
import torch

from model import ModelConfig


@pytest.fixture
def make_sequences():
    """(batch, steps, config, seed) -> binary frames (B, T, C, H, W) and wheel velocities (B, T, A) in rad/s
    on the scale of the real ones."""

    def make(batch: int, steps: int, config: ModelConfig, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        gen = torch.Generator().manual_seed(seed)
        shape = (batch, steps, config.target_channels[0], *config.image_shape)
        frames = (torch.rand(shape, generator=gen) > 0.8).float()
        actions = 15.0 * torch.rand(batch, steps, config.action_dim, generator=gen)
        return frames, actions

    return make


@pytest.fixture
def config() -> ModelConfig:
    """The default architecture (time constants above 1 in the upper layers, so Eq 9 leaks there)."""
    return ModelConfig()


@pytest.fixture(autouse=True)
def one_thread():
    """The test tensors are tiny: a second thread only adds synchronisation, and the machine may be shared."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
