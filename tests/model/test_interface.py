"""What every model name promises: registry, shapes, time alignment, step == sequence, checkpoints."""

import io
from dataclasses import replace

import pytest
import torch
from torch import nn

from model import MODEL_NAMES, ModelConfig, build_model
from model.config import PIXEL_LOSSES
from tests.model.helpers import random_sequences, randomised

TRAINABLE = [name for name in MODEL_NAMES if name != "copy_last"]


def test_registry_names():
    assert MODEL_NAMES == ("mtafa", "copy_last", "lstm", "lstm_action", "prednet", "mtafa_noaction", "convlstm_action")


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_build_model_sets_name_and_variant(name, config):
    model = build_model(name, config)
    assert model.name == name
    assert isinstance(model.config, ModelConfig)
    assert build_model(name, model.config).config == model.config  # rebuilding from a checkpoint is stable


def test_prednet_is_one_unit_without_action(config):
    model = build_model("prednet", config)
    assert model.config.num_units == 1 and not model.config.use_action
    assert model.attention is None
    assert build_model("mtafa", model.config).config.use_action  # the name, not the config, picks the variant


def test_unknown_name_lists_valid_ones(config):
    with pytest.raises(ValueError) as error:
        build_model("transformer", config)
    assert all(name in str(error.value) for name in MODEL_NAMES)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_sequence_shapes_and_range(name, config):
    frames, actions = random_sequences(3, 5, config)
    output = randomised(build_model(name, config))(frames, actions)
    assert output.predictions.shape == frames.shape
    assert output.predictions.min() >= 0 and output.predictions.max() <= 1
    layers = config.num_layers if name in ("mtafa", "prednet", "mtafa_noaction") else 1
    assert output.layer_errors.shape == (3, 5, layers)
    assert output.loss.shape == ()
    assert output.frame_error.shape == ()


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_step_reproduces_sequence(name, config):
    frames, actions = random_sequences(2, 7, config, seed=1)
    model = randomised(build_model(name, config))
    with torch.no_grad():
        output = model(frames, actions)
        state = model.init_state(2)
        torch.testing.assert_close(state.prediction, output.predictions[:, 0], rtol=0, atol=1e-6)
        for k in range(frames.shape[1] - 1):
            prediction, state, internals = model.step(frames[:, k], actions[:, k], state, return_internals=True)
            torch.testing.assert_close(prediction, output.predictions[:, k + 1], rtol=0, atol=1e-5)
            step_errors = torch.stack([e.mean((1, 2, 3)) for e in internals.errors], 1)  # (B, L)
            torch.testing.assert_close(step_errors, output.layer_errors[:, k], rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_step_without_internals_returns_none(name, config):
    frames, actions = random_sequences(1, 2, config)
    model = build_model(name, config)
    prediction, _, internals = model.step(frames[:, 0], actions[:, 0], model.init_state(1))
    assert internals is None and prediction.shape == frames[:, 0].shape


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_prediction_of_frame_t_sees_only_frames_and_actions_before_t(name, config):
    frames, actions = random_sequences(2, 6, config, seed=2)
    model = randomised(build_model(name, config))
    k = 3
    later_frames, later_actions = frames.clone(), actions.clone()
    later_frames[:, k:] = 1 - later_frames[:, k:]
    later_actions[:, k:] += 5.0
    with torch.no_grad():
        reference = model(frames, actions).predictions
        changed = model(later_frames, later_actions).predictions
    torch.testing.assert_close(changed[:, :k + 1], reference[:, :k + 1], rtol=0, atol=0)
    assert not torch.allclose(changed[:, k + 1], reference[:, k + 1])


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_action_k_acts_on_the_prediction_of_frame_k_plus_1(name, config):
    frames, actions = random_sequences(2, 6, config, seed=3)
    model = randomised(build_model(name, config))
    k = 2
    other = actions.clone()
    other[:, k] = 15.0 - other[:, k]
    other[:, -1] += 3.0  # the last action acts after the last frame: it must not matter
    with torch.no_grad():
        reference = model(frames, actions).predictions
        changed = model(frames, other).predictions
    torch.testing.assert_close(changed[:, :k + 1], reference[:, :k + 1], rtol=0, atol=0)
    uses_action = model.config.use_action and name != "copy_last"
    assert uses_action == (not torch.allclose(changed[:, k + 1], reference[:, k + 1]))


@pytest.mark.parametrize("pixel_loss", PIXEL_LOSSES)
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_loss_is_the_weighted_mean_of_scored_errors(name, pixel_loss, config):
    config = replace(config, pixel_loss=pixel_loss, head="residual" if pixel_loss == "cross_entropy" else config.head)
    frames, actions = random_sequences(2, 5, config, seed=4)
    output = randomised(build_model(name, config))(frames, actions)
    layers = output.layer_errors.shape[2]
    weights = torch.tensor(config.layer_loss_weights[:layers])
    terms = output.layer_errors.clone()  # (B, T, L)
    if pixel_loss == "squared":  # the frame layer's term is the next-frame MSE
        terms[..., 0] = (frames - output.predictions).square().mean((2, 3, 4))
    if pixel_loss == "cross_entropy":  # the pixels' binary cross-entropy, written out
        log_p, log_q = output.predictions.log().clamp(min=-100), (1 - output.predictions).log().clamp(min=-100)
        terms[..., 0] = -(frames * log_p + (1 - frames) * log_q).mean((2, 3, 4))
    expected = (terms[:, 1:] * weights).sum(-1).mean()  # time weight 0 at t = 0
    torch.testing.assert_close(output.loss, expected)
    torch.testing.assert_close(output.frame_error, output.layer_errors[:, 1:, 0].mean())
    # Eq 8 at the pixels: the two populations average to half the absolute error.
    half_abs = (frames - output.predictions).abs().mean((2, 3, 4)) / 2  # (B, T)
    torch.testing.assert_close(output.layer_errors[..., 0], half_abs)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_short_or_misshaped_sequences_are_clear_errors(name, config):
    model = build_model(name, config)
    frames, actions = random_sequences(2, 3, config)
    with pytest.raises(ValueError, match="T >= 2"):
        model(frames[:, :1], actions[:, :1])
    with pytest.raises(ValueError, match="frames"):
        model(frames[..., :6], actions)
    with pytest.raises(ValueError, match="actions"):
        model(frames, actions[..., :1])


@pytest.mark.parametrize("name", TRAINABLE)
def test_untrained_residual_models_copy_the_last_frame(name, config):
    config = replace(config, head="residual")
    frames, actions = random_sequences(2, 4, config)
    with torch.no_grad():
        predictions = build_model(name, config)(frames, actions).predictions
    torch.testing.assert_close(predictions[:, 1:], frames[:, :-1], rtol=0, atol=0.0100001)


@pytest.mark.parametrize("name", TRAINABLE)
def test_every_parameter_is_trained(name, config):
    frames, actions = random_sequences(2, 4, config)
    model = randomised(build_model(name, config))  # past the zero-initialised head, which blocks all else
    model(frames, actions).loss.backward()
    untrained = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert untrained == []


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_forward_and_step_create_no_modules_or_parameters(name, config, monkeypatch):
    frames, actions = random_sequences(2, 3, config)
    model = build_model(name, config)
    parameters = {n: id(p) for n, p in model.named_parameters()}
    modules = [id(m) for m in model.modules()]
    created = []
    original_init = nn.Module.__init__

    def counting_init(self, *args, **kwargs):
        created.append(type(self).__name__)
        original_init(self, *args, **kwargs)

    monkeypatch.setattr(nn.Module, "__init__", counting_init)
    model(frames, actions).loss.backward() if name != "copy_last" else model(frames, actions)
    state = model.init_state(2)
    model.step(frames[:, 0], actions[:, 0], state, return_internals=True)
    model.step(frames[:, 0], actions[:, 0], state)
    assert created == []
    assert {n: id(p) for n, p in model.named_parameters()} == parameters
    assert [id(m) for m in model.modules()] == modules


@pytest.mark.parametrize("name", TRAINABLE)
def test_checkpoint_round_trip_reproduces_outputs(name, config):
    frames, actions = random_sequences(2, 5, config, seed=5)
    torch.manual_seed(0)
    model = randomised(build_model(name, config))
    buffer = io.BytesIO()
    torch.save({"name": model.name, "config": model.config.to_dict(), "state": model.state_dict()}, buffer)
    buffer.seek(0)
    checkpoint = torch.load(buffer)
    torch.manual_seed(1)
    restored = build_model(checkpoint["name"], ModelConfig.from_dict(checkpoint["config"]))
    with torch.no_grad():
        expected = model(frames, actions)
        assert not torch.equal(restored(frames, actions).predictions, expected.predictions)
        restored.load_state_dict(checkpoint["state"])
        output = restored(frames, actions)
    assert torch.equal(output.predictions, expected.predictions)
    assert torch.equal(output.loss, expected.loss)


@pytest.mark.parametrize("name", [n for n in MODEL_NAMES if n != "copy_last"])
def test_an_untrained_direct_head_predicts_inside_its_clamp_for_every_seed(name):
    """A direct head whose every pixel starts at or below 0 gets no gradient and never trains (the wide preset's
    seed 2 with PyTorch's bias, RECIPE.md): the bias starts in the middle of the clamp's range."""
    frames, actions = random_sequences(2, 6, ModelConfig(), seed=1)
    for seed in range(10):
        torch.manual_seed(seed)
        model = build_model(name, ModelConfig())
        with torch.no_grad():
            predictions = model(frames, actions).predictions[:, 1:]
        assert ((predictions > 0) & (predictions < 1)).float().mean() > 0.9, seed
