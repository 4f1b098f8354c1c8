import torch

from model import build_model
from tests.model.helpers import random_sequences


def test_copy_last_predicts_the_previous_frame(config):
    frames, actions = random_sequences(2, 5, config)
    model = build_model("copy_last", config)
    assert list(model.parameters()) == []
    output = model(frames, actions)
    assert torch.equal(output.predictions[:, 1:], frames[:, :-1])
    assert torch.equal(output.predictions[:, 0], torch.zeros_like(frames[:, 0]))
    changed = (frames[:, 1:] != frames[:, :-1]).float().mean()
    torch.testing.assert_close(output.frame_error, changed / 2)  # binary frames: half the changed fraction


def test_lstm_sees_the_action_only_when_asked(config):
    with_action, without = build_model("lstm_action", config), build_model("lstm", config)
    pixels = config.image_shape[0] * config.image_shape[1]
    assert with_action.lstm.input_size == pixels + config.action_dim
    assert without.lstm.input_size == pixels


def test_baseline_internals_hold_the_pixel_errors(config):
    frames, actions = random_sequences(1, 2, config)
    for name in ("copy_last", "lstm"):
        model = build_model(name, config)
        state = model.init_state(1)
        _, _, internals = model.step(frames[:, 0], actions[:, 0], state, return_internals=True)
        assert len(internals.errors) == 1 and internals.errors[0].shape == (1, 2, *config.image_shape)
        assert internals.unit_outputs == [] and internals.attention == []
