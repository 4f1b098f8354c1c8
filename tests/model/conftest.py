"""Fixtures for the model tests."""

import pytest
import torch

from model import ModelConfig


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
