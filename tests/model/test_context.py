"""Carrying the state between chunks (truncated BPTT), detached upper targets, the new baselines."""

import pytest
import torch

from model import MODEL_NAMES, ModelConfig, build_model, carry_state


def _sequence(batch=3, steps=21, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = (torch.rand(batch, steps, 1, 8, 12, generator=g) > 0.7).float()  # (B, T, 1, H, W)
    actions = torch.randn(batch, steps, 2, generator=g) * 5  # (B, T, A) rad/s
    return frames, actions


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_chunks_sharing_a_frame_reproduce_the_whole_sequence(name):
    torch.manual_seed(0)
    model = build_model(name, ModelConfig())
    frames, actions = _sequence()
    whole = model(frames, actions)
    first = model(frames[:, :8], actions[:, :8])
    second = model(frames[:, 7:15], actions[:, 7:15], first.state)
    third = model(frames[:, 14:], actions[:, 14:], second.state)
    chunked = torch.cat([first.predictions, second.predictions[:, 1:], third.predictions[:, 1:]], 1)
    assert torch.allclose(chunked, whole.predictions, atol=1e-6)
    # The shared frame's prediction is the same in both chunks (scored once: t = 0 has no weight).
    assert torch.allclose(second.predictions[:, 0], first.predictions[:, -1], atol=1e-6)
    # The stepped online computation agrees with the chunked one.
    state = model.init_state(3)
    for k in range(frames.shape[1] - 1):
        prediction, state, _ = model.step(frames[:, k], actions[:, k], state)
        assert torch.allclose(prediction, whole.predictions[:, k + 1], atol=1e-5)


def test_carry_state_restarts_only_the_marked_rows_and_cuts_the_graph():
    torch.manual_seed(0)
    model = build_model("mtafa", ModelConfig())
    frames, actions = _sequence()
    out = model(frames[:, :6], actions[:, :6])
    fresh = model.init_state(3)
    carried = carry_state(out.state, fresh, torch.tensor([False, True, False]))
    for new, old, zero in zip(carried.cells, out.state.cells, fresh.cells):
        assert torch.equal(new[0], old[0].detach()) and torch.equal(new[2], old[2].detach())
        assert torch.equal(new[1], zero[1]) and not torch.equal(old[1], zero[1])
        assert not new.requires_grad
    assert torch.equal(carried.prediction[1], fresh.prediction[1].detach())


def test_detached_targets_change_training_not_predictions():
    frames, actions = _sequence()
    torch.manual_seed(0)
    paper = build_model("mtafa", ModelConfig(detach_targets=False))
    torch.manual_seed(0)
    detached = build_model("mtafa", ModelConfig(detach_targets=True))
    out_paper, out_detached = paper(frames, actions), detached(frames, actions)
    assert torch.equal(out_paper.predictions, out_detached.predictions)
    assert torch.equal(out_paper.layer_errors, out_detached.layer_errors)
    # The top layer's term at t = 0, where its prediction comes from the initial state alone, so that its only
    # path to the top target convolution is the direct one (later terms also reach it through the dynamics,
    # E_3(t-1) -> R_3(t), which stays): with the target's gradient that term pushes the target; detached, not.
    for model, out in ((paper, out_paper), (detached, out_detached)):
        model.zero_grad()
        out.layer_errors[:, 0, 2].mean().backward()
    assert paper.target_convs[1].weight.grad.abs().sum() > 0
    assert detached.target_convs[1].weight.grad is None or detached.target_convs[1].weight.grad.abs().sum() == 0
    assert detached.prediction_convs[2].bias.grad.abs().sum() > 0


def test_capacity_matched_controls():
    config = ModelConfig()
    sizes = {name: sum(p.numel() for p in build_model(name, config).parameters()) for name in MODEL_NAMES}
    assert abs(sizes["mtafa_noaction"] - sizes["mtafa"]) / sizes["mtafa"] < 0.001  # only the attention's 27
    assert abs(sizes["convlstm_action"] - sizes["mtafa"]) / sizes["mtafa"] < 0.02
    frames, actions = _sequence()
    torch.manual_seed(0)
    blind = build_model("mtafa_noaction", config)
    assert blind.name == "mtafa_noaction" and blind.config.num_units == 3
    assert torch.equal(blind(frames, actions).predictions, blind(frames, -actions).predictions)
    torch.manual_seed(0)
    conv = build_model("convlstm_action", config)
    assert not torch.equal(conv(frames, actions).predictions[:, 1:], conv(frames, -actions).predictions[:, 1:])


def test_unit_norm_targets_fix_the_targets_scale():
    frames, actions = _sequence()
    torch.manual_seed(0)
    model = build_model("mtafa", ModelConfig())
    assert model.config.unit_norm_targets and not model.config.target_bias
    assert all(conv.bias is None for conv in model.target_convs)
    before = model(frames, actions).predictions
    with torch.no_grad():
        for conv in model.target_convs:
            conv.weight.mul_(10.0)  # only the filters' directions matter
    assert torch.allclose(model(frames, actions).predictions, before, atol=1e-5)
    torch.manual_seed(0)
    free = build_model("mtafa", ModelConfig(unit_norm_targets=False))
    with torch.no_grad():
        for conv in free.target_convs:
            conv.weight.mul_(10.0)
    assert not torch.allclose(free(frames, actions).predictions, before, atol=1e-5)


def test_configs_written_before_the_target_fields_load_as_they_were_trained():
    old = ModelConfig().to_dict()
    for name in ("target_bias", "unit_norm_targets", "detach_targets", "convlstm_channels"):
        old.pop(name)
    loaded = ModelConfig.from_dict(old)
    assert loaded.target_bias and not loaded.unit_norm_targets  # the architecture they had
    model = build_model("mtafa", loaded)
    assert all(conv.bias is not None for conv in model.target_convs)
