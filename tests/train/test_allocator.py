"""train/allocator.py: with glibc's thresholds raised, a training step at batch 64 reuses the memory the last
one freed instead of faulting fresh pages in (thousands per step with glibc's defaults)."""

import platform
import subprocess
import sys

import pytest

SCRIPT = """
import resource, sys, torch
from train.allocator import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
from model import PRESETS, build_model
torch.manual_seed(0)
torch.set_num_threads(1)
model = build_model("mtafa", PRESETS["table1"])
frames, actions = (torch.rand(64, 12, 1, 8, 12) > 0.8).float(), 10 * torch.rand(64, 12, 2)

def step():
    model.zero_grad(set_to_none=True)
    model(frames, actions).loss.backward()

for _ in range(3):
    step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    step()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) // 3)
"""


@pytest.mark.skipif(platform.system() != "Linux" or not platform.libc_ver()[0].startswith("glibc"),
                    reason="the thresholds are glibc's")
def test_a_training_step_reuses_the_last_ones_memory():
    faults = {mode: int(subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True,
                                       check=True).stdout) for mode in ("default", "keep")}
    assert faults["keep"] < 200 < faults["default"] / 5, faults
