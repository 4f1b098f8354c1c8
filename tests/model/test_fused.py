"""The hand-written backwards against autograd through `forward_stepwise` (today's form of the model, step after
step): model/fused.py's (torch) and model/native.c's (C, where a compiler is found), the same predictions,
losses and gradients of every parameter, on every preset and option, and the same state to carry on."""

import dataclasses
import gc
import weakref

import pytest
import torch

from model import PRESETS, ModelConfig, build_model
from model.convs import KernelConv, UnrolledConv, make_conv, make_deconv
from model import native
from model.fused import _Forward
from tests.model.helpers import random_sequences, randomised

CASES = {
    "table1": ("mtafa", PRESETS["table1"]),
    "figures": ("mtafa", PRESETS["figures"]),
    "tau1": ("mtafa", PRESETS["tau1"]),
    "wide": ("mtafa", PRESETS["wide"]),
    "two_layer": ("mtafa", PRESETS["two_layer"]),
    "prednet": ("prednet", PRESETS["table1"]),
    "noaction": ("mtafa_noaction", PRESETS["table1"]),
    "residual": ("mtafa", dataclasses.replace(PRESETS["table1"], head="residual")),
    "absolute": ("mtafa", dataclasses.replace(PRESETS["table1"], pixel_loss="absolute")),
    "cross_entropy": ("mtafa", dataclasses.replace(PRESETS["table1"], head="residual", pixel_loss="cross_entropy")),
    "paper_loss": ("mtafa", dataclasses.replace(PRESETS["table1"], detach_targets=False, target_bias=True,
                                                unit_norm_targets=False)),
    "slow": ("mtafa", PRESETS["slow"]),
    "learned": ("mtafa", PRESETS["learned"]),
    "slow_cell": ("mtafa", PRESETS["slow_cell"]),
    "learned_cell": ("mtafa", dataclasses.replace(PRESETS["learned"], leak="cell")),
    "one_layer": ("mtafa", ModelConfig(target_channels=(1,), unit_channels=(4,), taus=(1.5,),
                                       layer_loss_weights=(1.0,))),
    "kernel5": ("mtafa", ModelConfig(kernel_size=5, padding=2, image_shape=(8, 12))),
    # Channel counts that fill no vector (the C path pads them; the top layer's 100 gates in its own
    # convolution), five units, pooling by 3.
    "odd_sizes": ("mtafa", ModelConfig(image_shape=(9, 18), pool_size=3, num_units=5, target_channels=(1, 3, 3),
                                       unit_channels=(5, 7, 5), taus=(1.0, 1.5, 2.0),
                                       layer_loss_weights=(1.0, 0.1, 0.1))),
}


@pytest.fixture(params=["native", "fused"])
def form(request):
    """`model.forward` with a graph through model/native.c, or through model/fused.py's torch form."""
    if request.param == "native" and native.load_library()[0] is None:
        pytest.skip(f"no C step here: {native.load_library()[1]}")
    with native.native_training(request.param == "native"):
        yield request.param


def _grads(loss: torch.Tensor, model: torch.nn.Module) -> dict[str, torch.Tensor]:
    names, params = zip(*model.named_parameters())
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    return {n: torch.zeros_like(p) if g is None else g for n, p, g in zip(names, params, grads)}


def _assert_same_grads(expected: dict, got: dict) -> None:
    """Each gradient to 5e-5 of its own largest entry, or of a thousandth of the largest of all: a one-entry
    bias whose gradient is a sum that nearly cancels differs more than that, relatively, between two
    summation orders (they differ in the float rounding of every term). 1e-5 failed about one run in ten on
    the tau1 case (oneDNN's summation order varies between runs); a wrong term would be off by far more."""
    overall = max(float(g.abs().max()) for g in expected.values())
    for name, g in expected.items():
        scale = max(float(g.abs().max()), 1e-3 * overall, 1e-12)
        torch.testing.assert_close(got[name] / scale, g / scale, rtol=0, atol=5e-5, msg=name)


@pytest.mark.parametrize("case", sorted(CASES))
def test_forward_and_gradients_equal_autograd(case, form):
    name, config = CASES[case]
    model = randomised(build_model(name, config))
    frames, actions = random_sequences(3, 7, model.config, seed=1)
    reference = model.forward_stepwise(frames, actions)
    fused = model(frames, actions)
    expected = "NativeSequenceFunctionBackward" if form == "native" else "SequenceFunctionBackward"
    assert type(fused.predictions.grad_fn).__name__ == expected
    torch.testing.assert_close(fused.predictions, reference.predictions, rtol=0, atol=1e-5)
    torch.testing.assert_close(fused.layer_errors, reference.layer_errors, rtol=0, atol=1e-5)
    torch.testing.assert_close(fused.loss, reference.loss, rtol=1e-6, atol=0)
    _assert_same_grads(_grads(reference.loss, model), _grads(fused.loss, model))


@pytest.mark.parametrize("case", ["table1", "residual"])
def test_gradients_through_the_final_state_and_a_carried_state(case, form):
    """Open-loop training steps on from the final state, and streams start from a carried one: gradients flow
    into and out of the sequence's state as through autograd's."""
    name, config = CASES[case]
    model = randomised(build_model(name, config))
    frames, actions = random_sequences(2, 9, model.config, seed=2)
    with torch.no_grad():
        carried = model.forward_stepwise(frames[:, :4], actions[:, :4]).state

    def loss_of(forward):
        out = forward(frames[:, 3:], actions[:, 3:], carried)
        prediction, state, _ = model.step(out.state.prediction, actions[:, -1], out.state)  # fed its own frame
        return out.loss + ((prediction - frames[:, -1]) ** 2).mean() + out.state.cells[1].square().mean()

    _assert_same_grads(_grads(loss_of(model.forward_stepwise), model), _grads(loss_of(model.forward), model))


def test_a_state_that_needs_gradients_gets_them(form):
    model = randomised(build_model("mtafa", PRESETS["table1"]))
    frames, actions = random_sequences(2, 5, model.config, seed=3)

    def state_grads(forward):
        state = model.init_state(2)
        # Layer 1's units are not read (tau = 1: R^d is the ConvLSTM output); every cell is.
        units = [u.add(0.1).requires_grad_() for u in state.unit_outputs[1:]]
        cells = [c.add(0.1).requires_grad_() for c in state.cells]
        state = state._replace(unit_outputs=(state.unit_outputs[0], *units), cells=tuple(cells))
        return torch.autograd.grad(forward(frames, actions, state).loss, units + cells)

    for expected, got in zip(state_grads(model.forward_stepwise), state_grads(model.forward)):
        torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-7)


def test_no_grad_forward_equals_the_graph_forward_and_trace_equals_steps(form):
    model = randomised(build_model("mtafa", PRESETS["figures"]))
    frames, actions = random_sequences(2, 6, model.config, seed=4)
    with torch.no_grad():
        plain = model(frames, actions)
    graph = model(frames, actions)
    torch.testing.assert_close(plain.predictions, graph.predictions.detach(), rtol=0, atol=1e-6)
    torch.testing.assert_close(plain.loss, graph.loss.detach(), rtol=1e-6, atol=0)
    mixed, targets = model.trace(frames, actions)
    state = model.init_state(2)
    with torch.no_grad():
        for t in range(6):
            _, state, internals = model.step(frames[:, t], actions[:, t], state, return_internals=True)
            for l in range(model.config.num_layers):
                torch.testing.assert_close(mixed[l][:, t], internals.mixed[l], rtol=0, atol=1e-5)
                torch.testing.assert_close(targets[l][:, t], internals.targets[l], rtol=0, atol=1e-5)


def test_a_sequence_frees_its_buffers_without_the_garbage_collector(form):
    """An output held by its own graph node would be a reference cycle through C++: the buffers of every
    training step would stay (this leaked 17 GB in a run before it was fixed)."""
    model = build_model("mtafa", PRESETS["table1"])
    frames, actions = random_sequences(2, 5, model.config)
    created = []
    run_class = native._NativeRun if form == "native" else _Forward
    original = run_class.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        created.append(weakref.ref(self))

    gc.disable()
    try:
        run_class.__init__ = spy
        out = model(frames, actions)
        out.loss.backward()
        del out
        assert created and created[0]() is None
        out = model(frames, actions)  # never backpropagated: freed with the graph
        del out
        assert created[1]() is None
    finally:
        run_class.__init__ = original
        gc.enable()


@pytest.mark.parametrize("case", ["table1", "tau1"])
def test_a_run_on_reused_buffers_equals_one_on_fresh_buffers(case):
    """The C path's runs hand their internal buffers on to the next run (`native._POOL`): a run after another
    one's, on other data, must give the same bits as a run on fresh buffers."""
    if native.load_library()[0] is None:
        pytest.skip(f"no C step here: {native.load_library()[1]}")
    name, config = CASES[case]
    model = randomised(build_model(name, config))
    frames, actions = random_sequences(3, 7, model.config, seed=1)
    other_frames, other_actions = random_sequences(3, 7, model.config, seed=2)

    def run(f, a):
        out = model(f, a)
        return out.predictions.detach(), out.layer_errors.detach(), _grads(out.loss, model)

    with native.native_training(True):
        native._POOL.local.free, native._POOL.local.bytes = {}, 0  # fresh buffers
        fresh = run(frames, actions)
        run(other_frames, other_actions)
        given = {t.data_ptr() for stack in native._POOL.local.free.values() for t in stack}
        reused = run(frames, actions)
        now = {t.data_ptr() for stack in native._POOL.local.free.values() for t in stack}
    assert given and now == given, "the third run took the second's buffers and gave them back"
    held = sum(t.nbytes for stack in native._POOL.local.free.values() for t in stack)
    assert native._POOL.local.bytes == held <= native._POOL.LIMIT
    limit, native._POOL.LIMIT = native._POOL.LIMIT, 0  # over the limit nothing is kept
    try:
        with native.native_training(True):
            native._POOL.local.free, native._POOL.local.bytes = {}, 0
            run(frames, actions)
        assert not any(native._POOL.local.free.values()) and native._POOL.local.bytes == 0
    finally:
        native._POOL.LIMIT = limit
    torch.testing.assert_close(reused[0], fresh[0], rtol=0, atol=0)
    torch.testing.assert_close(reused[1], fresh[1], rtol=0, atol=0)
    for key, grad in fresh[2].items():
        torch.testing.assert_close(reused[2][key], grad, rtol=0, atol=0, msg=key)


@pytest.mark.parametrize("shape, channels, kernel", [((8, 12), (4, 1), 3), ((2, 3), (24, 96), 3), ((4, 6), (8, 8), 5)])
def test_unrolled_convolution_is_the_convolution(shape, channels, kernel):
    """The two forms of model/convs.py compute the same map and the same gradients as torch's convolution (in
    float64, so that float32's rounding in another summation order does not blur a real difference)."""
    gen = torch.Generator().manual_seed(0)
    c_in, c_out = channels
    weight = torch.randn(c_out, c_in, kernel, kernel, generator=gen, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(c_out, generator=gen, dtype=torch.float64, requires_grad=True)
    x = torch.randn(5, c_in, *shape, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.nn.functional.conv2d(x, weight, bias, padding=kernel // 2)
    gy = torch.randn_like(y)
    gx, gw, gb = torch.autograd.grad(y, (x, weight, bias), gy)
    for conv in (UnrolledConv(weight, bias, shape, shape, kernel // 2), KernelConv(weight, bias, shape, kernel // 2)):
        with torch.no_grad():
            for got, expected in ((conv(x), y), (conv.input_grad(gy), gx), *zip(conv.weight_grad(x, gy), (gw, gb))):
                torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-10)
    assert isinstance(make_conv(weight, bias, (2, 3), 1), UnrolledConv)
    assert isinstance(make_conv(torch.zeros(48, 10, 3, 3), None, (8, 12), 1), KernelConv)


def test_unrolled_deconvolution_is_the_transposed_convolution():
    gen = torch.Generator().manual_seed(1)
    weight = torch.randn(8, 4, 2, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(4, generator=gen, dtype=torch.float64, requires_grad=True)
    x = torch.randn(3, 8, 4, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.nn.functional.conv_transpose2d(x, weight, bias, stride=2)
    gy = torch.randn_like(y)
    gx, gw, gb = torch.autograd.grad(y, (x, weight, bias), gy)
    conv = make_deconv(weight, bias, (4, 6), 2)
    assert isinstance(conv, UnrolledConv)
    with torch.no_grad():
        for got, expected in ((conv(x), y), (conv.input_grad(gy), gx), *zip(conv.weight_grad(x, gy), (gw, gb))):
            torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("case", sorted(CASES))
def test_trace_internals_equals_steps(case):
    """The fused pass behind the report's traces (`trace_internals`) against `step(..., return_internals=True)`
    step after step: predictions, unit outputs, mixed, attention and unit images, on every preset and head."""
    from train.internals import LAYER_KEYS, step_internals_batch, stepped_internals_batch

    name, config = CASES[case]
    model = randomised(build_model(name, config))
    frames, actions = random_sequences(3, 7, model.config, seed=5)
    fused = step_internals_batch(model, frames, actions, steps=6)
    stepped = stepped_internals_batch(model, frames, actions, steps=6)
    for a, b in zip(fused, stepped):
        assert a.predictions.shape == b.predictions.shape == (6, *frames.shape[2:])
        torch.testing.assert_close(torch.from_numpy(a.predictions), torch.from_numpy(b.predictions), rtol=0, atol=1e-5)
        for key in LAYER_KEYS:
            assert len(getattr(a, key)) == len(getattr(b, key)) == model.config.num_layers
            for x, y in zip(getattr(a, key), getattr(b, key)):
                assert x.shape == y.shape, key
                torch.testing.assert_close(torch.from_numpy(x), torch.from_numpy(y), rtol=0, atol=1e-5, msg=key)


def test_what_the_c_path_does_not_cover_takes_the_torch_form():
    """float64 (and any device but the CPU) runs model/fused.py whatever the switch says."""
    model = randomised(build_model("mtafa", PRESETS["table1"])).double()
    frames, actions = random_sequences(2, 4, model.config, seed=5)
    with native.native_training(True):
        out = model(frames.double(), actions.double())
    assert type(out.predictions.grad_fn).__name__ == "SequenceFunctionBackward"
