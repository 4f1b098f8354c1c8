"""Builders shared by the model tests."""

import torch
from torch import nn

from model import ModelConfig


def random_sequences(batch: int, steps: int, config: ModelConfig, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Binary frames (B, T, C, H, W) and wheel velocities (B, T, A) in rad/s on the scale of the real ones."""
    gen = torch.Generator().manual_seed(seed)
    frames = (torch.rand(batch, steps, config.target_channels[0], *config.image_shape, generator=gen) > 0.8).float()
    actions = 15.0 * torch.rand(batch, steps, config.action_dim, generator=gen)
    return frames, actions


def randomised(model: nn.Module, seed: int = 0) -> nn.Module:
    """Move every parameter off its initial value: the residual heads start at zero, which would hide how
    the prediction depends on the inputs."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.3 * torch.randn(parameter.shape, generator=gen))
    return model
