"""A recording worker that fails: the episodes finished before it are committed, and the same command resumes."""

import pytest

from collect import open_dataset, run
from collect.config import EpisodeTask
from tests.collect.conftest import assert_same_arrays, fake_config
from tests.collect.fake import fake_record


def failing_third(task: EpisodeTask):
    if task.episode_index == 2:
        raise RuntimeError("worker lost")
    return fake_record(task)


@pytest.mark.parametrize("workers", [0, 2])
def test_a_failed_episode_keeps_the_ones_before_it(tmp_path, workers):
    reference = tmp_path / "reference.zarr"
    run(fake_config(reference), recorder=fake_record)
    path = tmp_path / "d.zarr"
    with pytest.raises(RuntimeError, match="worker lost"):
        run(fake_config(path, workers=workers), recorder=failing_third)
    assert open_dataset(path).num_episodes == 2
    run(fake_config(path, workers=workers), recorder=fake_record)
    assert_same_arrays(reference, path)


def test_episodes_are_gathered_into_commits(tmp_path):
    each = run(fake_config(tmp_path / "each.zarr"), recorder=fake_record)["recorded_now"]
    gathered = run(fake_config(tmp_path / "gathered.zarr", commit_interval_s=3600.0),
                   recorder=fake_record)["recorded_now"]
    assert each["commits"] == each["episodes"] == 9
    assert gathered["commits"] == 1  # 9 short episodes, far below COMMIT_FRAMES: one commit at the end
    assert_same_arrays(tmp_path / "each.zarr", tmp_path / "gathered.zarr")


def test_a_failed_episode_keeps_the_gathered_ones_before_it(tmp_path):
    path = tmp_path / "d.zarr"
    with pytest.raises(RuntimeError, match="worker lost"):
        run(fake_config(path, commit_interval_s=3600.0), recorder=failing_third)
    assert open_dataset(path).num_episodes == 2
