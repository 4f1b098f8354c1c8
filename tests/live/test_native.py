"""The C step (live/native.py) against the eager step, on every preset and option it covers, and its fallbacks:
no compiler, a compiler that fails, a model it does not cover."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import model.native as native
from live.native import NativeStep
from model.native import load_library
from live.online import OnlineModel, _StepModule
from model import PRESETS, ModelConfig, build_model
from model.interface import flatten_state, unflatten_state

TOLERANCE = 1e-5

needs_compiler = pytest.mark.skipif(load_library()[0] is None, reason=f"no native step here: {load_library()[1]}")


def _perturbed(name: str, config: ModelConfig) -> torch.nn.Module:
    """A model whose parameters are all away from their initial values (the residual head starts at zero)."""
    torch.manual_seed(0)
    model = build_model(name, config).eval()
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(torch.randn_like(parameter) * 0.1)
    return model


def _drive(model: torch.nn.Module, steps: int = 16, seed: int = 1):
    """(eager outputs, native outputs with the state unpacked) for `steps` steps from the zero state."""
    leaves, spec = flatten_state(model.init_state(1))
    cfg = model.config
    eager = _StepModule(model, spec, cfg.num_layers)
    step, why = NativeStep.create(model, attention=True)
    assert step is not None, why
    gen = torch.Generator().manual_seed(seed)
    eager_leaves, native_leaves, pairs = list(leaves), list(leaves), []
    with torch.no_grad():
        for _ in range(steps):
            frame = (torch.rand(1, cfg.target_channels[0], *cfg.image_shape, generator=gen) > 0.6).float()
            action = torch.randn(1, cfg.action_dim, generator=gen) * 5
            e = eager(frame, action, *eager_leaves)
            n = step(frame, action, *native_leaves)
            pairs.append((e, [n[0], n[1], *step.unpack(n[2:])]))
            eager_leaves, native_leaves = list(e[2:]), list(n[2:])
    return pairs


def _worst(pairs) -> float:
    return max(float((a - b).abs().max()) for e, n in pairs for a, b in zip(e, n, strict=True))


@needs_compiler
@pytest.mark.parametrize("name", ["mtafa", "prednet", "mtafa_noaction"])
@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_the_c_step_is_the_eager_step_on_every_preset(preset, name):
    assert _worst(_drive(_perturbed(name, PRESETS[preset]))) <= TOLERANCE


OPTIONS = {
    "residual head": dict(head="residual"),
    "target biases, no unit norm": dict(target_bias=True, unit_norm_targets=False),
    "5x5 kernels": dict(kernel_size=5, padding=2),
    "one unit, four layers on 16x24, pool 2": dict(num_units=1, image_shape=(16, 24), target_channels=(1, 4, 8, 8),
                                                   unit_channels=(4, 8, 8, 8), taus=(1.0, 1.1, 1.3, 2.0),
                                                   layer_loss_weights=(1.0, 0.1, 0.1, 0.1)),
    "pool 3 on 9x12, five units, odd channels": dict(pool_size=3, image_shape=(9, 12), num_units=5,
                                                     target_channels=(1, 3), unit_channels=(5, 7), taus=(1.0, 1.5),
                                                     layer_loss_weights=(1.0, 0.1)),
    "three action inputs": dict(action_dim=3),
    "the cell leaks, learned taus": dict(leak="cell", learn_taus=True, taus=(1.5, 2.0, 3.0)),
}


@needs_compiler
@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_the_c_step_is_the_eager_step_under_every_option(option):
    config = dataclasses.replace(PRESETS["table1"], **OPTIONS[option])
    assert _worst(_drive(_perturbed("mtafa", config))) <= TOLERANCE


@needs_compiler
def test_a_state_moves_between_the_c_step_and_eager_and_back():
    model = _perturbed("mtafa", PRESETS["table1"])
    leaves, spec = flatten_state(model.init_state(1))
    step = NativeStep.create(model)[0]
    gen = torch.Generator().manual_seed(3)
    frames = (torch.rand(6, 1, 1, 8, 12, generator=gen) > 0.6).float()
    actions = torch.randn(6, 1, 2, generator=gen) * 5
    with torch.no_grad():
        reference, state = [], model.init_state(1)
        for frame, action in zip(frames, actions):
            prediction, state, _ = model.step(frame, action, state)
            reference.append(prediction)
        mixed, flat = [], leaves
        for t, (frame, action) in enumerate(zip(frames, actions)):
            if t % 2:  # eager from the unpacked C state, the C step from eager's leaves
                prediction, new, _ = model.step(frame, action, unflatten_state(step.unpack(flat), spec))
                flat = flatten_state(new)[0]
            else:
                prediction, *flat = step(frame, action, *flat)
            mixed.append(prediction)
    assert max(float((a - b).abs().max()) for a, b in zip(mixed, reference)) <= TOLERANCE


@needs_compiler
def test_the_online_model_runs_the_c_step_and_its_rollouts_match_eager():
    model = _perturbed("mtafa", PRESETS["table1"])
    fast, eager = OnlineModel(model, "mtafa"), OnlineModel(model, "mtafa", jit=False)
    assert fast.form == "native" and fast.traced and eager.form == "eager"
    assert OnlineModel(model, "mtafa", native=False).form == "traced"
    rng = np.random.default_rng(0)
    commands = [torch.from_numpy(rng.normal(0, 5, (1, 2)).astype(np.float32)) for _ in range(8)]
    with torch.no_grad():
        for k in range(12):
            frame = (rng.random((8, 12)) > 0.7).astype(np.uint8)
            a, weights_a, _ = fast.step(frame, commands[k % 8], attention=True)
            b, weights_b, _ = eager.step(frame, commands[k % 8], attention=True)
            assert np.abs(a - b).max() <= TOLERANCE
            assert np.abs(np.stack(weights_a) - np.stack(weights_b)).max() <= TOLERANCE
            if k == 6:  # internals (the eager step) in between
                _, _, reps = fast.step(frame, commands[0], internals=True)
                eager.step(frame, commands[0], internals=True)
                assert reps is not None and reps[0].shape == (3, 4, 8, 12)
        assert np.abs(fast.rollout(commands) - eager.rollout(commands)).max() <= TOLERANCE


@needs_compiler
def test_a_wrong_state_is_refused_by_name():
    model = build_model("mtafa", PRESETS["table1"]).eval()
    step = NativeStep.create(model)[0]
    leaves = flatten_state(model.init_state(1))[0]
    frame, action = torch.zeros(1, 1, 8, 12), torch.zeros(1, 2)
    with pytest.raises(ValueError, match="state tensors expected"):
        step(frame, action, *leaves[:-1])
    with pytest.raises(ValueError, match="state tensor 0 has shape"):
        step(frame, action, torch.zeros(1, 12, 4, 6), *leaves[1:])
    with pytest.raises(ValueError, match="flat state"):
        step(frame, action, torch.zeros(7))
    with pytest.raises(ValueError, match="a frame"):
        step(torch.zeros(1, 1, 8, 8), action, *leaves)


def test_models_it_does_not_cover_say_why():
    for name in ("copy_last", "lstm_action", "convlstm_action"):
        step, why = NativeStep.create(build_model(name, ModelConfig()))
        assert step is None and "no native step" in why
    step, why = NativeStep.create(build_model("mtafa", ModelConfig()).double())
    assert step is None and "float32" in why


@pytest.fixture
def fresh_library(monkeypatch, tmp_path):
    """load_library from an empty cache in tmp_path; the session's library restored after."""
    monkeypatch.setenv("LINETRACER_CACHE", str(tmp_path))
    load_library.cache_clear()
    yield tmp_path
    load_library.cache_clear()


def test_without_a_compiler_the_online_model_traces(fresh_library, monkeypatch):
    monkeypatch.setattr(native, "_compiler", lambda: None)
    library, why = load_library()
    assert library is None and "no C compiler" in why
    predictor = OnlineModel(build_model("mtafa", PRESETS["table1"]), "mtafa")
    assert predictor.form == "traced"


def test_a_compiler_that_fails_leaves_the_trace(fresh_library, monkeypatch, tmp_path):
    failing = tmp_path / "cc"
    failing.write_text("#!/bin/sh\necho 'cc: error: out of luck' >&2\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CC", str(failing))
    library, why = load_library()
    assert library is None and "could not compile" in why and "out of luck" in why
    assert not list((fresh_library / "native").glob("*.so"))  # nothing half-written left in the cache


@needs_compiler
def test_the_compiled_step_is_cached_and_reused(fresh_library):
    assert load_library()[0] is not None
    built = list((fresh_library / "native").glob("native-*.so"))
    assert len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    load_library.cache_clear()
    assert load_library()[0] is not None
    assert [p.stat().st_mtime_ns for p in (fresh_library / "native").glob("native-*.so")] == [stamp]


@needs_compiler
def test_a_corrupt_cached_library_is_refused_and_the_trace_runs(fresh_library):
    assert load_library()[0] is not None
    (built,) = (fresh_library / "native").glob("native-*.so")
    built.unlink()  # a new file in its place: this process's mapping of the library stays intact
    built.write_bytes(b"not a shared object")
    # A fresh process: this one would be handed the library it already loaded from that path.
    script = ("from live.native import load_library; from live.online import OnlineModel; "
              "from model import PRESETS, build_model; library, why = load_library(); print(library is None, why); "
              "print(OnlineModel(build_model('mtafa', PRESETS['table1']), 'mtafa').form)")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                         env={**os.environ, "LINETRACER_CACHE": str(fresh_library)}).stdout.splitlines()
    assert out[0].startswith("True loading") and out[1] == "traced"


@needs_compiler
def test_a_c_step_that_disagrees_with_eager_is_refused(monkeypatch):
    honest = NativeStep.__call__

    def off_by_a_little(self, frame, action, *leaves):
        out = honest(self, frame, action, *leaves)
        return (out[0] + 1e-3, *out[1:])  # a wrong kernel is off by far more than its rounding

    monkeypatch.setattr(NativeStep, "__call__", off_by_a_little)
    assert OnlineModel(_perturbed("mtafa", PRESETS["table1"]), "mtafa").form == "traced"
