"""MT-AFA-PredNet's own equations: Eq 9's time constants, independent units, the action attention, gradients."""

import dataclasses

import pytest
import torch
import torch.nn.functional as F
from torch.func import functional_call

from model import PRESETS, ModelConfig, MTAFAPredNet
from tests.model.helpers import random_sequences, randomised


def run_steps(model: MTAFAPredNet, frames: torch.Tensor, actions: torch.Tensor, steps: int):
    """The state after `steps` steps from the initial state."""
    state = model.init_state(frames.shape[0])
    for k in range(steps):
        _, state, _ = model.step(frames[:, k], actions[:, k], state)
    return state


def unit_slice(config: ModelConfig, layer: int, unit: int) -> slice:
    """Channels of one unit in the state's (B, N C_l, h, w) tensors."""
    channels = config.unit_channels[layer]
    return slice(unit * channels, (unit + 1) * channels)


def test_internals_shapes(config):
    frames, actions = random_sequences(2, 3, config)
    model = MTAFAPredNet(config)
    with torch.no_grad():
        _, _, internals = model.step(frames[:, 0], actions[:, 0], model.init_state(2), return_internals=True)
    N = config.num_units
    for l in range(config.num_layers):
        h, w = config.layer_shape(l)
        C, A = config.unit_channels[l], config.target_channels[l]
        assert internals.unit_outputs[l].shape == (2, N, C, h, w)
        assert internals.mixed[l].shape == (2, C, h, w)
        assert internals.attention[l].shape == (2, N)
        assert internals.errors[l].shape == (2, 2 * A, h, w)
        assert internals.unit_images[l].shape == (2, N, A, h, w)
    assert internals.unit_images[0].min() >= 0 and internals.unit_images[0].max() <= 1


def test_unit_images_are_each_unit_alone(config):
    """With all attention on one unit, the model's prediction is that unit's image."""
    frames, actions = random_sequences(2, 4, config, seed=1)
    model = randomised(MTAFAPredNet(config))
    with torch.no_grad():
        model.attention.weight.zero_()
        model.attention.bias.copy_(torch.tensor([0.0, 50.0, 0.0] * config.num_layers))  # unit 1 everywhere
        state = run_steps(model, frames, actions, 2)
        prediction, _, internals = model.step(frames[:, 2], actions[:, 2], state, return_internals=True)
    torch.testing.assert_close(internals.unit_images[0][:, 1], prediction)
    torch.testing.assert_close(internals.mixed[0], internals.unit_outputs[0][:, 1])


@pytest.mark.parametrize("layer", [0, 2])
def test_tau1_is_a_plain_convlstm_update(layer):
    config = PRESETS["tau1"]
    frames, actions = random_sequences(2, 4, config, seed=2)
    model = randomised(MTAFAPredNet(config))
    N, C = config.num_units, config.unit_channels[layer]
    with torch.no_grad():
        before = run_steps(model, frames, actions, 3)
        _, after, internals = model.step(frames[:, 3], actions[:, 3], before, return_internals=True)
        inputs = [internals.errors[layer], before.mixed[layer]]  # E_l(t-1), R_l(t-1)
        if layer + 1 < config.num_layers:
            inputs.append(model.deconvs[layer](internals.mixed[layer + 1]))  # DeConv(R_{l+1}(t))
        x = torch.cat(inputs, 1)
        weight, bias = model.gate_convs[layer].weight, model.gate_convs[layer].bias
        for d in range(N):
            def gate(j):  # gate j of (i, f, o, g) for unit d: the layout documented in _top_down
                rows = slice(j * N * C + d * C, j * N * C + (d + 1) * C)
                return F.conv2d(x, weight[rows], bias[rows], padding=config.padding)

            cell = torch.sigmoid(gate(1)) * before.cells[layer][:, unit_slice(config, layer, d)] \
                + torch.sigmoid(gate(0)) * torch.tanh(gate(3))
            hidden = torch.sigmoid(gate(2)) * torch.tanh(cell)
            torch.testing.assert_close(after.cells[layer][:, unit_slice(config, layer, d)], cell)
            torch.testing.assert_close(internals.unit_outputs[layer][:, d], hidden)


def test_eq9_keeps_one_minus_one_over_tau_of_the_old_output(config):
    frames, actions = random_sequences(2, 4, config, seed=3)
    model = randomised(MTAFAPredNet(config))
    with torch.no_grad():
        before = run_steps(model, frames, actions, 3)
        _, reference, _ = model.step(frames[:, 3], actions[:, 3], before)
        for layer, tau in enumerate(config.taus):
            delta = torch.randn_like(before.unit_outputs[layer])
            outputs = list(before.unit_outputs)
            outputs[layer] = outputs[layer] + delta
            _, moved, _ = model.step(frames[:, 3], actions[:, 3], before._replace(unit_outputs=tuple(outputs)))
            change = moved.unit_outputs[layer] - reference.unit_outputs[layer]
            torch.testing.assert_close(change, (1 - 1 / tau) * delta, rtol=1e-4, atol=1e-5)
            if tau == 1.0:
                assert torch.equal(moved.unit_outputs[layer], reference.unit_outputs[layer])


def test_larger_tau_changes_slower():
    """Same weights, same inputs: the upper layers of the "figures" preset move less per step."""
    fast, slow = PRESETS["tau1"], PRESETS["figures"]
    frames, actions = random_sequences(4, 12, fast, seed=4)
    torch.manual_seed(0)
    fast_model = randomised(MTAFAPredNet(fast))
    slow_model = MTAFAPredNet(slow)
    slow_model.load_state_dict(fast_model.state_dict())

    def mean_change(model, layer):
        with torch.no_grad():
            state = model.init_state(4)
            changes = []
            for k in range(frames.shape[1]):
                _, new, _ = model.step(frames[:, k], actions[:, k], state)
                if k > 2:
                    changes.append((new.unit_outputs[layer] - state.unit_outputs[layer]).abs().mean())
                state = new
        return torch.stack(changes).mean()

    assert mean_change(slow_model, 2) < 0.8 * mean_change(fast_model, 2)


def test_units_keep_independent_state(config):
    frames, actions = random_sequences(2, 4, config, seed=5)
    model = randomised(MTAFAPredNet(config))
    layer, N = 1, config.num_units
    with torch.no_grad():
        before = run_steps(model, frames, actions, 3)
        # Distinct weights give distinct units (no aliasing of one unit's state into another's).
        units = before.unit_outputs[layer]
        for d in range(1, N):
            assert not torch.allclose(units[:, unit_slice(config, layer, 0)], units[:, unit_slice(config, layer, d)])
        cells = before.cells[layer].clone()
        cells[:, unit_slice(config, layer, 0)] += 1.0
        cells_all = list(before.cells)
        cells_all[layer] = cells
        _, reference, _ = model.step(frames[:, 3], actions[:, 3], before)
        _, moved, _ = model.step(frames[:, 3], actions[:, 3], before._replace(cells=tuple(cells_all)))
    mine, others = unit_slice(config, layer, 0), slice(config.unit_channels[layer], None)
    assert not torch.allclose(moved.cells[layer][:, mine], reference.cells[layer][:, mine])
    assert torch.equal(moved.cells[layer][:, others], reference.cells[layer][:, others])
    assert torch.equal(moved.unit_outputs[layer][:, others], reference.unit_outputs[layer][:, others])


def test_attention_is_a_distribution_that_follows_the_action(config):
    frames, actions = random_sequences(2, 2, config, seed=6)
    model = MTAFAPredNet(config)
    with torch.no_grad():
        state = model.init_state(2)
        _, _, left = model.step(frames[:, 0], torch.tensor([[15.0, 2.0]] * 2), state, return_internals=True)
        _, _, right = model.step(frames[:, 0], torch.tensor([[2.0, 15.0]] * 2), state, return_internals=True)
    for l in range(config.num_layers):
        for weights in (left.attention[l], right.attention[l]):
            assert (weights > 0).all()
            torch.testing.assert_close(weights.sum(-1), torch.ones(2))
        assert not torch.allclose(left.attention[l], right.attention[l], atol=1e-3)


def test_attention_receives_gradients(config):
    frames, actions = random_sequences(2, 4, config, seed=7)
    model = randomised(MTAFAPredNet(config))
    model(frames, actions).loss.backward()
    assert model.attention.weight.grad.abs().sum() > 0
    assert model.attention.bias.grad.abs().sum() > 0


def test_without_action_units_are_mixed_equally():
    config = dataclasses.replace(ModelConfig(), use_action=False)
    frames, actions = random_sequences(2, 2, config)
    model = MTAFAPredNet(config)
    assert model.attention is None
    with torch.no_grad():
        _, _, internals = model.step(frames[:, 0], actions[:, 0], model.init_state(2), return_internals=True)
    torch.testing.assert_close(internals.attention[0], torch.full((2, 3), 1 / 3))
    torch.testing.assert_close(internals.mixed[0], internals.unit_outputs[0].mean(1))


@pytest.mark.parametrize("head", ["residual", "direct"])
def test_gradcheck(head):
    config = ModelConfig(image_shape=(4, 4), target_channels=(1, 2), unit_channels=(2, 2), num_units=2,
                         taus=(1.0, 1.5), layer_loss_weights=(1.0, 0.1), head=head,
                         detach_targets=False)  # detached targets are a chosen non-gradient: only exact without
    torch.manual_seed(0)
    model = randomised(MTAFAPredNet(config)).double()
    gen = torch.Generator().manual_seed(0)
    # Frames strictly inside (0, 1) keep the residual head away from its saturation kinks.
    frames = (0.2 + 0.6 * torch.rand(1, 3, 1, 4, 4, generator=gen, dtype=torch.float64)).requires_grad_()
    actions = (10 * torch.rand(1, 3, 2, generator=gen, dtype=torch.float64)).requires_grad_()

    def outputs(frames, actions):
        output = model(frames, actions)
        return output.loss, output.predictions

    assert torch.autograd.gradcheck(outputs, (frames, actions))
    # Every kind of parameter (each numerical derivative costs two forward passes, so not every weight).
    names = [n for n, p in model.named_parameters() if n.endswith("bias") or n.startswith("attention")
             or n == "target_convs.0.weight"]
    values = tuple(model.get_parameter(n).detach().clone().requires_grad_() for n in names)

    def loss_of_parameters(*values):
        return functional_call(model, dict(zip(names, values)), (frames.detach(), actions.detach())).loss

    assert torch.autograd.gradcheck(loss_of_parameters, values)


def moving_bars(steps: int, width: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Two sequences of a vertical bar moving a column per step, right or left as the wheels command."""
    frames = torch.zeros(2, steps, 1, 8, 12)
    for k in range(steps):
        frames[0, k, 0, :, 1 + k:1 + k + width] = 1.0
        frames[1, k, 0, :, 8 - k:8 - k + width] = 1.0
    actions = torch.tensor([[10.0, 4.0], [4.0, 10.0]])[:, None].expand(2, steps, 2).contiguous()
    return frames, actions


@pytest.mark.parametrize("head", ["residual", "direct"])
def test_overfits_one_tiny_batch(head):
    frames, actions = moving_bars(6)
    torch.manual_seed(0)
    model = MTAFAPredNet(dataclasses.replace(ModelConfig(), head=head))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(300):  # the residual head, sure of the last frame at first, takes the longer
        out = model(frames, actions)
        optimizer.zero_grad()
        out.loss.backward()
        optimizer.step()
        # The next-frame MSE: the upper layers' terms chase targets that keep changing (detach_targets).
        losses.append(float(((out.predictions[:, 1:] - frames[:, 1:]) ** 2).mean().detach()))
    assert losses[-1] < 0.15 * losses[0]


def test_learned_time_constants_stay_at_least_one_and_train():
    config = PRESETS["learned"]
    model = MTAFAPredNet(config)
    assert model.taus == pytest.approx(list(config.taus), rel=1e-6)
    with torch.no_grad():
        model.tau_logits.copy_(torch.tensor([-30.0, 0.0, 30.0]))
    taus = model.taus
    assert taus[0] >= 1.0 and taus[0] == pytest.approx(1.0, abs=1e-6) and taus[2] == pytest.approx(31.0, rel=1e-3)
    frames, actions = random_sequences(2, 5, config, seed=3)
    model(frames, actions).loss.backward()
    assert model.tau_logits.grad is not None and model.tau_logits.grad[1].abs() > 0


def test_the_cell_leak_moves_a_slow_cell_a_tau_th_of_the_way():
    """leak = "cell": c(t) = (1 - 1/tau) c(t-1) + (1/tau) (f c(t-1) + i g), so the top layer's cell (whose
    inputs are the state's, the same for both forms) moves 1/tau of the way of the plain ConvLSTM update's."""
    frames, actions = random_sequences(2, 4, PRESETS["slow"], seed=5)
    plain = randomised(MTAFAPredNet(PRESETS["slow"]))
    leaky = MTAFAPredNet(PRESETS["slow_cell"])
    leaky.load_state_dict(plain.state_dict())
    with torch.no_grad():
        state = run_steps(plain, frames, actions, 3)
        _, plain_next, _ = plain.step(frames[:, 3], actions[:, 3], state)
        _, leaky_next, _ = leaky.step(frames[:, 3], actions[:, 3], state)
    top, tau = len(PRESETS["slow"].taus) - 1, PRESETS["slow"].taus[-1]
    expected = state.cells[top] + (plain_next.cells[top] - state.cells[top]) / tau
    torch.testing.assert_close(leaky_next.cells[top], expected, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(leaky_next.cells[top], plain_next.cells[top], atol=1e-3)
