"""The batched open-loop rollouts of train/evaluate.py give what stepping each start's rollout at batch 1 gives,
for every model kind (their states keep the batch in different dimensions: nn.LSTM's in the second)."""

import numpy as np
import pytest
import torch

from model import MODEL_NAMES, ModelConfig, batch_dims, build_model, concat_states
from train.evaluate import rollout_errors
from train.scoring import ROLLOUT_FEEDS, model_step, rollout


@torch.no_grad()
def stepwise_rollout_errors(model, frames, actions, horizon, every):
    """The plain form: the model stepped through the episode at batch 1, each start rolled out alone."""
    sums = np.zeros((len(ROLLOUT_FEEDS), horizon))
    starts, step, state, predicted = 0, model_step(model), model.init_state(1), None
    for k in range(frames.shape[0]):
        if k >= 1 and k % every == 0 and k + horizon <= frames.shape[0]:
            starts += 1
            for mode, feed in enumerate(ROLLOUT_FEEDS):
                sums[mode, 0] += float(((predicted[0] - frames[k]) ** 2).sum())
                ahead = rollout(step, predicted, state, [actions[k + h][None] for h in range(horizon - 1)], feed)
                for h, p in enumerate(ahead, start=1):
                    sums[mode, h] += float(((p[0] - frames[k + h]) ** 2).sum())
        predicted, state, _ = model.step(frames[k][None], actions[k][None], state)
    return sums[0], sums[1], starts


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_batched_rollouts_equal_stepwise(name):
    torch.manual_seed(0)
    model = build_model(name, ModelConfig()).eval()
    frames = (torch.rand(47, 1, 8, 12) > 0.7).float()
    actions = torch.randn(47, 2)
    batched = rollout_errors(model, frames, actions, horizon=6, every=5)
    plain = stepwise_rollout_errors(model, frames, actions, horizon=6, every=5)
    assert batched[2] == plain[2] == 8  # starts 5, 10, ..., 40 (40 + 6 <= 47)
    np.testing.assert_allclose(batched[0], plain[0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(batched[1], plain[1], rtol=1e-4, atol=1e-5)


def test_no_start_fits():
    model = build_model("mtafa", ModelConfig()).eval()
    soft, binary, starts = rollout_errors(model, torch.zeros(5, 1, 8, 12), torch.zeros(5, 2), horizon=6, every=2)
    assert starts == 0 and not soft.any() and not binary.any()


def _map(state, fn):
    if isinstance(state, torch.Tensor):
        return fn(state)
    values = [_map(s, fn) for s in state]
    return type(state)(*values) if hasattr(state, "_fields") else type(state)(values)


def _flat(state):
    return [state] if isinstance(state, torch.Tensor) else [t for s in state for t in _flat(s)]


def _flat_dims(dims):
    return [dims] if isinstance(dims, int) else [d for x in dims for d in _flat_dims(x)]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_concat_states_keeps_rows_in_order(name):
    model = build_model(name, ModelConfig())
    dims = batch_dims(model)
    ones = _map(model.init_state(1), torch.ones_like)
    joined = concat_states([_map(model.init_state(2), torch.zeros_like), ones], dims)
    assert [t.shape for t in _flat(joined)] == [t.shape for t in _flat(model.init_state(3))]
    # rows 0-1 along each tensor's batch dimension are the first state's, row 2 the second's
    for tensor, dim in zip(_flat(joined), _flat_dims(dims)):
        assert bool((tensor.narrow(dim, 0, 2) == 0).all()) and bool((tensor.select(dim, 2) == 1).all())
