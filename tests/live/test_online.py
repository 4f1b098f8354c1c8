"""The online loop's numbers against offline computations on the episode it recorded."""

from pathlib import Path

import numpy as np
import pytest
import torch

from collect import keys
from collect.dataset import Dataset
from envs import ControllerPolicy, LineTracerEnv
from live.loop import LoopConfig, drive
from live.online import LatencyHistogram, OnlineModel
from model.interface import flatten_state, unflatten_state
from model import ModelConfig, build_model
from robot import ControllerConfig
from train.checkpoint import load_model
from train.evaluate import evaluate_model

STEPS = 160


def _env(track: str = "base") -> LineTracerEnv:
    return LineTracerEnv(track=track)


def _controller(env: LineTracerEnv) -> ControllerPolicy:
    return ControllerPolicy(env, config=ControllerConfig().without_noise())


def _one_episode_dataset(frames: np.ndarray, actions: np.ndarray) -> Dataset:
    """The recorded episode as the dataset `linetracer-eval` reads (in memory, the keys it uses)."""
    data = {keys.IMAGE: frames, keys.ACTION: actions.astype(np.float32)}
    meta = {keys.EPISODE_ENDS: np.array([len(frames)]), keys.VARIANT: np.array([0])}
    return Dataset(Path("recorded-online"), data, meta, {"vocab": {keys.VOCAB_VARIANT: ["base"]}})


@pytest.fixture(scope="module")
def tiny_model(tiny_checkpoint):
    torch.set_num_threads(1)
    model, _ = load_model(tiny_checkpoint)
    return model


@pytest.mark.parametrize("jit", [True, False], ids=["traced", "eager"])
def test_online_error_equals_linetracer_eval_on_the_recorded_episode(tiny_model, jit):
    env = _env("junction")
    predictor = OnlineModel(tiny_model, "mtafa", jit=jit)
    assert predictor.traced == jit
    result = drive(env, _controller(env), predictor, LoopConfig(steps=STEPS, seed=3, record=True))
    env.close()
    frames, actions = result.trace[keys.IMAGE], result.trace[keys.ACTION]
    assert frames.shape == (STEPS, 8, 12) and actions.shape == (STEPS, 2)
    offline = evaluate_model(tiny_model, _one_episode_dataset(frames, actions), [0], horizon=1, every=10**9)
    online = predictor.score.metrics()
    assert online["scored_frames"] == offline["frames"]["scored"] == STEPS - 1
    assert online["mse_soft"] == pytest.approx(offline["mse_soft"], abs=1e-6, rel=1e-5)
    assert online["mse_binary"] == pytest.approx(offline["mse_binary"], abs=1e-9)
    copy_last = evaluate_model(build_model("copy_last", ModelConfig()), _one_episode_dataset(frames, actions), [0],
                               horizon=1, every=10**9)
    assert online["copy_last_mse"] == pytest.approx(copy_last["mse_soft"], abs=1e-9)
    # The trained model is not copy-last-frame, so the equality above is about the model.
    assert abs(online["mse_soft"] - online["copy_last_mse"]) > 1e-5


class _Recording:
    """The controller, keeping every image it was given."""

    def __init__(self, env):
        self.inner = _controller(env)
        self.images = []

    def reset(self, seed):
        self.inner.reset(seed)

    def __call__(self, obs):
        self.images.append(np.array(obs["image"]))
        return self.inner(obs)


def test_delayed_policy_sees_frames_k_steps_old_and_the_model_stream_is_scored_late(tiny_model):
    delay = 4
    env = _env()
    policy = _Recording(env)
    predictor = OnlineModel(tiny_model, "mtafa")
    result = drive(env, policy, predictor, LoopConfig(steps=STEPS, sensor_delay=delay, record=True))
    env.close()
    frames, actions = result.trace[keys.IMAGE], result.trace[keys.ACTION]
    seen = np.stack(policy.images)
    assert np.array_equal(seen[delay:], frames[:-delay])
    assert all(np.array_equal(s, frames[0]) for s in seen[:delay])
    # The model got the frames as they arrived: 0 .. STEPS - delay - 1, with their commands.
    n = STEPS - delay
    offline = evaluate_model(tiny_model, _one_episode_dataset(frames[:n], actions[:n]), [0], horizon=1, every=10**9)
    assert predictor.score.metrics()["scored_frames"] == n - 1
    assert predictor.score.metrics()["mse_soft"] == pytest.approx(offline["mse_soft"], abs=1e-6, rel=1e-5)
    delayed_sq = sum(int(np.count_nonzero(frames[k - delay] != frames[k])) for k in range(delay, STEPS))
    assert result.delayed.binary_sq == delayed_sq and result.delayed.frames == STEPS - delay


@pytest.mark.parametrize("feed", ["binary", "soft"])
@torch.no_grad()
def test_compensation_is_the_k_step_open_loop_prediction_with_the_true_past_commands(tiny_model, feed):
    delay = 3
    env = _env()
    policy = _Recording(env)
    predictor = OnlineModel(tiny_model, "mtafa")
    result = drive(env, policy, predictor, LoopConfig(steps=STEPS, sensor_delay=delay, compensate=True,
                                                     rollout_feed=feed, record=True))
    env.close()
    frames = torch.from_numpy(result.trace[keys.IMAGE].astype(np.float32)).unsqueeze(1)  # (T, 1, H, W)
    actions = torch.from_numpy(result.trace[keys.ACTION])  # (T, 2)
    state, sq, seen = tiny_model.init_state(1), 0.0, np.stack(policy.images)
    for k in range(delay, STEPS):
        j = k - delay
        prediction, state, _ = tiny_model.step(frames[j:j + 1], actions[j:j + 1], state)
        rolled, s = prediction, state
        for i in range(j + 1, k):
            fed = rolled if feed == "soft" else (rolled > 0.5).float()
            rolled, s, _ = tiny_model.step(fed, actions[i:i + 1], s)
        sq += float(((rolled[0, 0] - frames[k, 0]) ** 2).sum())
        assert np.array_equal(seen[k], (rolled[0, 0].numpy() > 0.5).astype(np.uint8)), f"step {k}"
    assert result.compensated.frames == STEPS - delay
    assert result.compensated.soft_sq == pytest.approx(sq, rel=1e-5)
    assert result.rollout_latency.count == STEPS - delay


def test_latency_histogram_quantiles_match_numpy():
    rng = np.random.default_rng(0)
    samples = rng.lognormal(mean=np.log(8e-4), sigma=0.5, size=5000)
    hist = LatencyHistogram()
    for s in samples:
        hist.add(float(s))
    assert hist.count == 5000
    assert hist.quantile(0.5) == pytest.approx(np.median(samples), rel=0.02)
    assert hist.quantile(0.99) == pytest.approx(np.percentile(samples, 99), rel=0.02)
    assert hist.counts.nbytes < 20_000  # constant memory, however long the run


class _Branchy(torch.nn.Module):
    """A model whose step branches on the data: a trace would bake in one branch."""

    name = "branchy"

    def __init__(self):
        super().__init__()
        self.config = ModelConfig()
        self.scale = torch.nn.Parameter(torch.ones(()))

    def init_state(self, batch):
        return (torch.zeros(batch, 1, 8, 12),)

    def step(self, frame, action, state, return_internals=False):
        prediction = frame * self.scale if float(frame.sum()) > 30 else (1 - frame) * self.scale
        return prediction, (prediction,), None


def test_a_step_that_does_not_trace_faithfully_runs_eagerly():
    predictor = OnlineModel(_Branchy(), "branchy", jit=True)
    assert not predictor.traced
    frame = np.zeros((8, 12), np.uint8)
    with torch.no_grad():
        prediction, _, _ = predictor.step(frame, torch.zeros(1, 2))
    assert np.all(prediction == 1.0)  # the branch this frame takes, not the one a trace recorded


@pytest.mark.parametrize("name", ["mtafa", "lstm", "copy_last"])
def test_a_model_state_flattens_to_its_tensors_and_back_unchanged(name):
    # The models' states are NamedTuples of tensors and of tuples of tensors (mtafa's per-layer entries).
    model = build_model(name, ModelConfig(image_shape=(8, 12), num_units=2))
    state = model.init_state(1)
    state = model.step(torch.rand(1, 1, 8, 12), torch.rand(1, 2), state)[1]
    leaves, spec = flatten_state(state)
    assert leaves and all(isinstance(leaf, torch.Tensor) for leaf in leaves)
    rebuilt = unflatten_state([leaf.clone() for leaf in leaves], spec)
    assert type(rebuilt) is type(state) and rebuilt._fields == state._fields
    for field in state._fields:
        original, again = getattr(state, field), getattr(rebuilt, field)
        assert type(again) is type(original)
        for a, b in zip(*(flatten_state(x)[0] for x in (original, again)), strict=True):
            assert torch.equal(a, b)
    with pytest.raises(ValueError, match="fewer tensors"):
        unflatten_state(leaves[:-1], spec)
    with pytest.raises(ValueError, match="more tensors"):
        unflatten_state([*leaves, leaves[0]], spec)
