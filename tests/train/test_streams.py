"""Episode streams (truncated BPTT batches), automatic threads, layer activity."""

import numpy as np
import pytest
import torch

from collect import open_dataset
from model import ModelConfig, build_model
from train.activity import layer_activity
from train.checkpoint import load_checkpoint
from train.config import TrainConfig
from train.streams import EpisodeStreams
from train.threads import available_cores, resolve_threads
from tests.train.test_train import _Killed, killed_after_checkpoint
from train.trainer import run


def test_streams_walk_episodes_in_chunks_that_share_a_frame(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    ids = np.arange(ds.num_episodes)
    streams = EpisodeStreams(ds, ids, length=10, batch=3, rng=np.random.default_rng(0))
    images = ds.data["observation.image"]
    previous = None
    restarts = 0
    for _ in range(60):
        before = streams.state.episodes.copy(), streams.state.positions.copy()
        frames, actions, restart = streams.next()
        assert frames.shape == (3, 10, 8, 12) and actions.shape == (3, 10, 2)
        for b in range(3):
            episode, position = before[0][b], before[1][b]
            start = ds.episode_starts[episode] + position
            assert np.array_equal(frames[b], images[start:start + 10])
            assert position + 10 <= ds.episode_lengths[episode]
            assert restart[b] == (position == 0)
            if previous is not None and not restart[b]:
                assert np.array_equal(frames[b, 0], previous[b, -1])  # continues the last chunk
        restarts += int(restart.sum())
        previous = frames
    assert restarts > 0  # 120-step episodes: every stream moved on to new episodes


def test_resumed_stream_training_matches_an_uninterrupted_run(tiny_dataset, tmp_path, monkeypatch):
    def cfg(out, steps, **kw):
        return TrainConfig(data=str(tiny_dataset), out=out, steps=steps, batch=3, window=8, eval_every=4,
                           log_every=0, rerun="none", progress=False, threads=1, sampling="streams", **kw)

    whole = run(cfg(tmp_path / "whole", 12))
    with monkeypatch.context() as patch:  # killed right after its step-4 checkpoint
        killed_after_checkpoint(patch, 4)
        with pytest.raises(_Killed):
            run(cfg(tmp_path / "parts", 12))
    resumed = run(cfg(tmp_path / "parts", 12, resume=True))
    assert resumed.train_loss == whole.train_loss
    a, b = load_checkpoint(tmp_path / "whole"), load_checkpoint(tmp_path / "parts")
    assert a["streams"] == b["streams"]
    assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])
    # The history records each layer's activity over the held-out episodes.
    activity = a["history"][-1]["val_activity"]
    assert len(activity["temporal_std"]) == 3 and activity["temporal_std_ratio"][0] == 1.0


def test_automatic_threads_leave_half_the_cores():
    cores = available_cores()
    assert resolve_threads(3) == 3
    assert resolve_threads(0) == max(cores // 2, 1)
    assert resolve_threads(0, processes=cores) == 1
    with pytest.raises(ValueError, match="threads"):
        resolve_threads(-1)


def test_layer_activity_finds_a_dead_layer():
    torch.manual_seed(0)
    model = build_model("mtafa", ModelConfig())
    frames = (torch.rand(2, 30, 1, 8, 12) > 0.7).float()
    actions = torch.randn(2, 30, 2) * 5
    alive = layer_activity(model, frames, actions)
    assert alive["temporal_std"][0] > 0 and alive["constant_target_channels"][0] is None
    with torch.no_grad():  # kill the top layer's targets: all-negative filters on non-negative errors
        model.target_convs[1].weight.fill_(-1.0)
    dead = layer_activity(model, frames, actions)
    assert dead["constant_target_channels"][2] == 1.0
    assert dead["constant_channels"][2] == [True] * 8


def test_open_loop_frames_train_and_move_the_streams_back(tiny_dataset, tmp_path):
    ds = open_dataset(tiny_dataset)
    streams = EpisodeStreams(ds, np.arange(ds.num_episodes), length=10, batch=2, rng=np.random.default_rng(0),
                             stride=10 - 3 - 1)
    before = streams.state.positions.copy()
    frames, _, restart = streams.next()
    moved = streams.state.positions - before
    assert all(m == 6 for m, r in zip(moved, streams.state.positions) if r != 0)
    cfg = TrainConfig(data=str(tiny_dataset), out=tmp_path / "ol", steps=4, batch=2, window=10, open_loop=3,
                      eval_every=4, log_every=0, rerun="none", progress=False, threads=1)
    result = run(cfg)
    assert np.isfinite(result.train_loss)
    with pytest.raises(ValueError, match="open-loop"):
        TrainConfig(data=str(tiny_dataset), out=tmp_path / "x", window=10, open_loop=8).validate()


def test_cosine_schedule_falls_to_a_tenth():
    from train.trainer import learning_rate

    cfg = TrainConfig(data="d", out="o", steps=101, lr=0.01)
    assert learning_rate(cfg, 0) == pytest.approx(0.01)
    assert learning_rate(cfg, 50) == pytest.approx(0.0055)
    assert learning_rate(cfg, 100) == pytest.approx(0.001)
    assert learning_rate(TrainConfig(data="d", out="o", lr=0.01, lr_schedule="constant"), 999) == 0.01


class _MarkedStore:
    """The arrays EpisodeStreams reads, by hand: two episodes of 6 frames (4 x 3 pixels) with two marks."""

    def __init__(self):
        from collect import keys

        n, shape = 12, (4, 3)
        image = np.full((n, *shape), keys.NO_MARK, dtype=np.int16)
        image[2, 0, 0] = 0  # mark 0 enters at row 2 (one pixel) and is still in view at row 3 (two)
        image[3, 0:2, 0] = 0
        image[9, 1, 2] = 5  # mark 5 enters at row 9 beside the still visible mark 4
        image[9, 3, 1] = 4
        image[8, 3, 1] = 4
        mark = np.array([-1, -1, 0, 0, -1, -1, -1, -1, 4, 5, -1, -1], dtype=np.int16)
        onset = np.zeros(n, dtype=bool)
        onset[[2, 8, 9]] = True
        self.data = {keys.IMAGE: np.zeros((n, *shape), np.uint8), keys.ACTION: np.zeros((n, 2), np.float32),
                     keys.MARK_IMAGE: image, keys.MARK: mark, keys.MARK_ONSET: onset}
        self.episode_starts, self.episode_lengths, self.path = np.array([0, 6]), np.array([6, 6]), "marked"


def test_onset_pixels_are_the_pixels_of_the_mark_entering_the_view():
    store = _MarkedStore()
    streams = EpisodeStreams(store, np.arange(2), length=6, batch=2, rng=np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="before the first"):
        streams.onset_pixels()
    streams.next()
    mask = streams.onset_pixels()
    assert mask.shape == (2, 6, 4, 3) and mask.dtype == bool
    for b, start in enumerate(streams.last_rows[:, 0]):
        expected = np.zeros((6, 4, 3), dtype=bool)
        if start == 0:
            expected[2, 0, 0] = True  # only the entering frame, not the next one where the mark grows
        else:
            expected[2, 3, 1] = True  # mark 4 at its onset (row 8)
            expected[3, 1, 2] = True  # row 9: mark 5 enters; mark 4, still in view, is not counted
        np.testing.assert_array_equal(mask[b], expected)


def test_the_onset_term_adds_only_the_onset_pixels_error_over_every_scored_pixel():
    from train.trainer import onset_term

    torch.manual_seed(0)
    predictions = torch.rand(2, 5, 1, 4, 3, requires_grad=True)
    frames = torch.randint(0, 2, (2, 5, 1, 4, 3)).float()
    onsets = torch.zeros(2, 5, 1, 4, 3, dtype=torch.bool)
    assert onset_term(predictions, frames, onsets).item() == 0.0
    onsets[1, 3, 0, 2, 1] = True
    onsets[0, 0, 0, 0, 0] = True  # frame 0 is never scored
    term = onset_term(predictions, frames, onsets)
    expected = (predictions[1, 3, 0, 2, 1] - frames[1, 3, 0, 2, 1]) ** 2 / (2 * 4 * 4 * 3)
    assert term.item() == pytest.approx(expected.item())
    term.backward()
    assert int((predictions.grad != 0).sum()) == 1


def test_onset_weight_refuses_a_store_without_marks_and_window_sampling(tiny_dataset, tmp_path):
    with pytest.raises(ValueError, match="needs a store with marks"):
        run(TrainConfig(data=str(tiny_dataset), out=tmp_path / "w", steps=1, onset_weight=10, rerun="none",
                        progress=False, threads=1))
    with pytest.raises(ValueError, match="sampling streams"):
        TrainConfig(data="d", out="o", onset_weight=10, sampling="windows")
    with pytest.raises(ValueError, match="onset-weight"):
        TrainConfig(data="d", out="o", onset_weight=-1.0)


def test_open_loop_frames_are_scored_by_the_models_own_pixel_loss():
    from train.trainer import _with_open_loop

    torch.manual_seed(0)
    model = build_model("mtafa", ModelConfig(head="residual", pixel_loss="cross_entropy"))
    frames = (torch.rand(2, 8, 1, 8, 12) > 0.7).float()
    actions = torch.rand(2, 8, 2) * 15
    forced = 5
    out = model(frames[:, :forced], actions[:, :forced])
    state, fed, terms = out.state, out.state.prediction, []
    for t in range(forced - 1, 7):  # the open-loop frames 5..7, each from the model's own prediction
        fed, state, _ = model.step(fed, actions[:, t], state)
        terms.append(torch.nn.functional.binary_cross_entropy(fed, frames[:, t + 1]))
    expected = (out.loss * (forced - 1) + torch.stack(terms).sum()) / (forced - 1 + len(terms))
    torch.testing.assert_close(_with_open_loop(model, out, frames, actions, forced), expected)
