"""--device cuda: the fused sequence and a training run on a GPU (skipped, with the reason, without one)."""

import pytest
import torch

from model import PRESETS, build_model
from tests.model.helpers import random_sequences, randomised
from train.checkpoint import load_checkpoint
from train.config import TrainConfig
from train.trainer import run

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


def test_the_fused_sequence_on_the_gpu_equals_the_cpu():
    model = randomised(build_model("mtafa", PRESETS["learned"]))
    frames, actions = random_sequences(4, 9, model.config, seed=7)
    cpu = model(frames, actions)
    grads_cpu = torch.autograd.grad(cpu.loss, list(model.parameters()))
    gpu_model = model.cuda()
    gpu = gpu_model(frames.cuda(), actions.cuda())
    grads_gpu = torch.autograd.grad(gpu.loss, list(gpu_model.parameters()))
    torch.testing.assert_close(gpu.predictions.cpu(), cpu.predictions, rtol=1e-4, atol=1e-5)
    for a, b in zip(grads_cpu, grads_gpu):
        scale = float(a.abs().max()) + 1e-8
        torch.testing.assert_close(b.cpu() / scale, a / scale, rtol=0, atol=1e-4)


def test_a_training_run_on_the_gpu(tiny_dataset, tmp_path):
    result = run(TrainConfig(data=str(tiny_dataset), out=tmp_path / "run", steps=6, batch=4, eval_every=3,
                             device="cuda", rerun="none", progress=False))
    assert result.step == 6 and load_checkpoint(result.checkpoint)["train_config"]["device"] == "cuda"
