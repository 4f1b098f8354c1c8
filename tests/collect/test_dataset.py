"""The reader: episodes, windows that never cross an episode boundary, splits, fingerprints."""

import numpy as np
import pytest

from collect import keys, open_dataset
from tests.collect.conftest import make_fake


def test_episodes_partition_the_steps(shared_fake):
    ds = open_dataset(shared_fake)
    assert ds.num_episodes == 9 and len(ds) == 9
    lengths = ds.episode_lengths
    assert len(set(lengths.tolist())) > 1  # the fake ends some episodes early
    assert ds.num_frames == lengths.sum()
    for e in range(ds.num_episodes):
        ep = ds.episode(e)
        assert len(ep[keys.IMAGE]) == lengths[e]
        assert (ep[keys.EPISODE_INDEX] == e).all()
    np.testing.assert_array_equal(ds.episode(-1)[keys.ACTION], ds.episode(8)[keys.ACTION])
    with pytest.raises(IndexError):
        ds.episode(9)


@pytest.mark.parametrize("length,stride", [(1, 1), (7, 1), (16, 5), (40, 3)])
def test_windows_never_cross_an_episode_boundary(shared_fake, length, stride):
    ds = open_dataset(shared_fake)
    ids = np.array([0, 2, 3, 5, 8])
    windows = ds.windows(ids, length=length, stride=stride)
    expected = sum(max(0, (int(ds.episode_lengths[e]) - length) // stride + 1) for e in ids)
    assert len(windows) == expected > 0
    assert set(windows.index[:, 0].tolist()) <= set(ids.tolist())
    for j in range(len(windows)):
        episode = windows.get(j, keys.EPISODE_INDEX)
        assert len(episode) == length and (episode == windows.index[j, 0]).all()
        frames = windows.get(j, keys.FRAME_INDEX)
        np.testing.assert_array_equal(frames, windows.index[j, 1] + np.arange(length))
    frames, actions = windows.get(len(windows) - 1)
    assert frames.shape == (length, 8, 12) and frames.dtype == np.uint8
    assert actions.shape == (length, 2) and actions.dtype == np.float32
    batch_frames, batch_actions = windows.batch([0, len(windows) - 1])
    assert batch_frames.shape == (2, length, 8, 12) and batch_actions.shape == (2, length, 2)
    np.testing.assert_array_equal(batch_frames[1], frames)
    np.testing.assert_array_equal(batch_actions[1], actions)


def test_windows_longer_than_every_episode_are_empty(shared_fake):
    ds = open_dataset(shared_fake)
    assert len(ds.windows(length=int(ds.episode_lengths.max()) + 1)) == 0
    with pytest.raises(ValueError, match="length and stride"):
        ds.windows(length=0)
    with pytest.raises(IndexError):
        ds.windows([99], length=2)


def test_split_by_episode_is_disjoint_stratified_and_seeded(tmp_path):
    path = tmp_path / "d.zarr"
    make_fake(path, episodes=10, steps=5)
    ds = open_dataset(path)
    train, val = ds.split(val_fraction=0.2, seed=1)
    assert set(train) | set(val) == set(range(ds.num_episodes)) and not set(train) & set(val)
    variants = np.array(ds.episode_variants)
    for name in ds.variants:
        assert (variants[val] == name).sum() == 2  # 20% of each variant's 10 episodes
    again = ds.split(val_fraction=0.2, seed=1)
    np.testing.assert_array_equal(again[1], val)
    assert not np.array_equal(ds.split(val_fraction=0.2, seed=2)[1], val)
    assert len(ds.split(val_fraction=0.0)[1]) == 0


def test_split_by_variant_holds_out_whole_variants(shared_fake):
    ds = open_dataset(shared_fake)
    train, val = ds.split(by="variant", val_variants=["junction"])
    variants = np.array(ds.episode_variants)
    assert set(variants[val]) == {"junction"} and "junction" not in set(variants[train])
    train, val = ds.split(val_fraction=0.3, by="variant", seed=0)
    assert len(set(variants[val])) == 1 and not set(variants[val]) & set(variants[train])
    with pytest.raises(ValueError, match="not in the dataset"):
        ds.split(by="variant", val_variants=["variant3"])
    with pytest.raises(ValueError, match="no training episodes"):
        ds.split(by="variant", val_variants=["base", "junction", "random"])
    with pytest.raises(ValueError, match="by must be"):
        ds.split(by="track")


def test_fingerprint_is_stable_and_sees_the_data(tmp_path):
    a, b, c = tmp_path / "a.zarr", tmp_path / "b.zarr", tmp_path / "c.zarr"
    make_fake(a)
    make_fake(b, workers=2)
    make_fake(c, seed=6)
    fa = open_dataset(a).fingerprint()
    assert fa == open_dataset(a).fingerprint() == open_dataset(b).fingerprint()
    assert fa != open_dataset(c).fingerprint()
    assert len(fa) == 64
