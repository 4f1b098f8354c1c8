"""`linetracer-bench model --online-forms` times every form of the online step on the same steps: the trace
must agree with the eager step it times against (the compiled forms need minutes and a compiler: the bench)."""

import torch

from bench.model import online_forms
from model import PRESETS, build_model


def test_online_forms_times_eager_and_trace_on_the_same_steps():
    torch.manual_seed(0)
    rows = online_forms(build_model("mtafa", PRESETS["table1"]), steps=12, warmup=2, blocks=1, compiled=False)
    assert [r["form"] for r in rows] == ["eager", "TorchScript trace (linetracer-run)"]
    assert rows[0]["max_diff"] == 0.0 and rows[1]["max_diff"] <= 1e-5
    assert all(r["median_ms"] > 0 for r in rows)
