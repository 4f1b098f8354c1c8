"""--backend ray: the same arrays as the process backend, crash-safe and resumable, on a local Ray instance
of 2 CPUs started by the runner (as `linetracer-collect --backend ray` does without --ray-address)."""

import sys

import pytest

from collect import CollectConfig, open_dataset, run
from collect.config import EpisodeTask
from collect.keys import DatasetError
from tests.collect.conftest import assert_same_arrays
from tests.collect.fake import fake_record

ray = pytest.importorskip("ray")
# The Ray workers do not have the tests on their path: ship the fake recorders by value.
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def failing_after_two(task: EpisodeTask):
    """The fake recorder, but the third episode of the plan dies (a lost node, a crashed worker)."""
    if task.episode_index == 2:
        raise RuntimeError("worker lost")
    return fake_record(task)


def config(path, **overrides) -> CollectConfig:
    fields = dict(out=str(path), variants="base,junction", episodes=3, steps=40, seed=5, workers=2, progress=False)
    fields.update(overrides)
    return CollectConfig(**fields)


def test_ray_backend_matches_the_process_backend_and_resumes_after_a_lost_task(tmp_path):
    reference = tmp_path / "process.zarr"
    run(config(reference, workers=0), recorder=fake_record)
    path = tmp_path / "ray.zarr"
    with pytest.raises(Exception, match="worker lost"):
        run(config(path, backend="ray"), recorder=failing_after_two)
    assert not ray.is_initialized()  # the runner's own instance is shut down, even on an error
    assert open_dataset(path).num_episodes == 2  # what finished before the lost task is committed
    summary = run(config(path, backend="ray"), recorder=fake_record)
    assert summary["recorded_now"]["episodes"] == 4
    assert_same_arrays(reference, path)


def test_ray_backend_records_real_episodes_like_the_process_backend(tmp_path):
    reference, path = tmp_path / "process.zarr", tmp_path / "ray.zarr"
    run(config(reference, episodes=1, steps=30, workers=0))
    run(config(path, episodes=1, steps=30, backend="ray"))
    assert_same_arrays(reference, path)


def test_ray_flags_are_checked():
    with pytest.raises(ValueError, match="backend"):
        CollectConfig(out="x", backend="spark")
    with pytest.raises(ValueError, match="workers"):
        CollectConfig(out="x", backend="ray", workers=0)
    with pytest.raises(ValueError, match="ray_address"):
        CollectConfig(out="x", ray_address="auto")


def test_missing_ray_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(DatasetError, match="pip install"):
        run(config(tmp_path / "d.zarr", backend="ray"), recorder=fake_record)
