"""`linetracer-bench model --online-forms` times every form of the online step on the same steps: the trace and
the C step must agree with the eager step they are timed against, output and state (torch.compile's forms need
minutes: the bench)."""

import torch

from bench.model import online_forms
from model.native import load_library
from model import PRESETS, build_model


def test_online_forms_times_eager_and_trace_on_the_same_steps():
    torch.manual_seed(0)
    rows = online_forms(build_model("mtafa", PRESETS["table1"]), steps=12, warmup=2, blocks=1, compiled=False)
    forms = [r["form"] for r in rows]
    assert forms[:2] == ["eager", "TorchScript trace"]
    assert forms[2:] == (["C step (linetracer-run)"] if load_library()[0] is not None else [])
    assert rows[0]["max_diff"] == 0.0 and all(r["max_diff"] <= 1e-5 for r in rows[1:])
    assert all(r["median_ms"] > 0 for r in rows)
