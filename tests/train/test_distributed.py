"""torchrun with 2 CPU processes of batch B trains as 1 process of batch 2B (train/distributed.py)."""

import subprocess
import sys

import pytest
import torch

from train.checkpoint import load_checkpoint
from train.cli import main

COMMON = ["--steps", "4", "--window", "6", "--eval-every", "2", "--rerun", "none", "--threads", "1",
          "--no-progress", "--seed", "3"]


# MT-AFA-PredNet only: its fused sequence function is what DDP must see through (a plain module like the LSTM
# baselines has nothing of its own there, and each case costs two torchrun start-ups)
@pytest.mark.parametrize("model", ["mtafa"])
def test_two_ranks_of_batch_b_match_one_process_of_batch_2b(tiny_dataset, tmp_path, model):
    single, ranks = tmp_path / "single", tmp_path / "ranks"
    assert main(["--data", str(tiny_dataset), "--out", str(single), "--batch", "4", "--model", model, *COMMON]) == 0
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "train.cli",
         "--data", str(tiny_dataset), "--out", str(ranks), "--batch", "2", "--model", model, *COMMON],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    a, b = load_checkpoint(single), load_checkpoint(ranks)
    assert a["step"] == b["step"] == 4
    for key, value in a["model_state"].items():
        torch.testing.assert_close(b["model_state"][key], value, rtol=1e-4, atol=1e-5, msg=key)
    for ha, hb in zip(a["history"], b["history"], strict=True):
        assert hb["train_loss"] == pytest.approx(ha["train_loss"], rel=1e-4)
        assert hb["val_loss"] == pytest.approx(ha["val_loss"], rel=1e-4)
    assert b["train_config"]["batch"] == 2  # per rank, as given
