"""What a recorded dataset holds: keys, shapes, dtypes, alignment of frames and commands, metadata."""

import json

import numpy as np
import zarr

from collect import keys, open_dataset
from robot import BRANCHES


def test_keys_shapes_and_dtypes_of_a_recorded_dataset(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    assert ds.num_episodes == 4 and ds.variants == ["base", "junction"]
    n = ds.num_frames
    assert n == int(ds.episode_lengths.sum()) and n <= 4 * 120
    assert set(ds.data) == set(keys.DATA_SPECS)
    for key, (tail, dtype) in keys.DATA_SPECS.items():
        assert ds.data[key].shape == (n, *tail), key
        assert ds.data[key].dtype == dtype, key
    assert ds.data[keys.IMAGE].shape == (n, 8, 12)
    assert ds.data[keys.ACTION].dtype == np.float32
    assert ds.meta[keys.EPISODE_ENDS].dtype == np.int64
    assert set(np.unique(ds.data[keys.IMAGE])) <= {0, 1}
    for key, dtype in keys.META_SPECS.items():
        assert ds.meta[key].shape == (4,) and ds.meta[key].dtype == dtype, key


def test_plain_zarr_sees_the_layout_robot_learning_users_expect(tiny_dataset):
    root = zarr.open_group(str(tiny_dataset), mode="r")
    assert root.metadata.zarr_format == 3
    n = root.attrs["commit"]["num_frames"]
    assert root["data/observation.image"].shape == (n, 8, 12)
    assert root["data/action"].shape == (n, 2)
    assert root["meta/episode_ends"][-1] == n
    attrs = root.attrs.asdict()
    assert attrs["schema_version"] == keys.SCHEMA_VERSION
    assert "i_{k+1}" in attrs["alignment"]
    run = attrs["runs"][0]
    assert run["config"]["variants"] == ["base", "junction"] and run["config"]["steps"] == 120
    assert "controller" in run["config"] and "sim" in run["config"]
    assert run["versions"]["zarr"] == zarr.__version__
    json.dumps(attrs)  # every attribute is plain JSON


def test_steps_are_aligned_frame_then_the_command_executed_after_it(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    for e in range(ds.num_episodes):
        ep = ds.episode(e)
        t = len(ep[keys.TIMESTAMP])
        np.testing.assert_allclose(np.diff(ep[keys.TIMESTAMP]), 0.02, atol=1e-9)
        assert ep[keys.TIMESTAMP][0] == 0.0  # frame 0 is the reset's observation
        np.testing.assert_array_equal(ep[keys.FRAME_INDEX], np.arange(t))
        assert (ep[keys.EPISODE_INDEX] == e).all()
        # At rest after reset the measured wheels are still; the first command then moves them.
        assert np.abs(ep[keys.WHEEL_VELOCITY][0]).max() < 0.5
        assert np.abs(ep[keys.ACTION][0]).max() > 1.0
        # The measured wheel velocity at k+1 follows the command of step k more than the one of k+1.
        lag = np.abs(ep[keys.WHEEL_VELOCITY][1:] - ep[keys.ACTION][:-1]).mean()
        lead = np.abs(ep[keys.WHEEL_VELOCITY][:-1] - ep[keys.ACTION][1:]).mean()
        assert lag < lead


def test_labels_and_episode_meta(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    vocab = ds.vocab
    assert vocab[keys.VOCAB_BRANCH] == list(BRANCHES)
    assert vocab[keys.VOCAB_VARIANT][: len(keys.INITIAL_TRACK_VOCAB)] == list(keys.INITIAL_TRACK_VOCAB)
    lines = {vocab[keys.VOCAB_LINE][i] for i in np.unique(ds.data[keys.LABEL_LINE])}
    assert "main" in lines
    junction = ds.data[keys.LABEL_JUNCTION]
    assert junction.min() >= keys.NO_JUNCTION and junction.max() < len(vocab[keys.VOCAB_JUNCTION])
    assert (ds.data[keys.LABEL_BRANCH_CHOICE] < len(BRANCHES)).all()
    assert np.abs(ds.data[keys.LABEL_CROSS_TRACK]).max() < 0.1  # the controller stays on the line
    info = [ds.episode_info(e) for e in range(ds.num_episodes)]
    assert [i["variant"] for i in info] == ["base", "junction", "base", "junction"]  # interleaved
    assert all(i["track_seed"] == -1 for i in info)
    assert len({i["seed"] for i in info}) == 4
    assert not any(i["lap_completed"] for i in info)  # 2.4 s is far from a lap
    assert all(i["line_losses"] == 0 for i in info)
