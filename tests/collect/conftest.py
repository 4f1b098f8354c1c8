"""Fixtures of the collect tests: datasets from the fake recorder (no physics) and helpers."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from collect import CollectConfig, open_dataset, run
from tests.collect.fake import fake_record


def fake_config(path: Path, **overrides) -> CollectConfig:
    fields = dict(out=str(path), variants="base,junction,random", episodes=3, steps=40, seed=5, workers=0,
                  progress=False, commit_interval_s=0.0)  # a commit per episode: the storage tests count them
    fields.update(overrides)
    return CollectConfig(**fields)


def make_fake(path: Path, **overrides) -> dict:
    """Collect with the fake recorder; returns the summary."""
    return run(fake_config(path, **overrides), recorder=fake_record)


def assert_same_arrays(a: Path, b: Path) -> None:
    """Every data/ and meta/ array of two datasets is equal (values, dtypes, shapes)."""
    da, db = open_dataset(a), open_dataset(b)
    for group_a, group_b in ((da.data, db.data), (da.meta, db.meta)):
        assert sorted(group_a) == sorted(group_b)
        for key in group_a:
            assert group_a[key].dtype == group_b[key].dtype, key
            np.testing.assert_array_equal(group_a[key], group_b[key], err_msg=key)
    assert da.vocab == db.vocab


@pytest.fixture(scope="session")
def _fake_template(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fake") / "fake.zarr"
    make_fake(path)
    return path


@pytest.fixture
def fake_dataset(_fake_template, tmp_path) -> Path:
    """A fresh copy of a fake dataset (3 variants x 3 episodes, lengths 20 or 40) to damage or extend."""
    path = tmp_path / "fake.zarr"
    shutil.copytree(_fake_template, path)
    return path


@pytest.fixture(scope="session")
def shared_fake(_fake_template) -> Path:
    """The fake dataset itself, for tests that only read it."""
    return _fake_template


def fail_commit_record(monkeypatch, error: type[Exception]) -> None:
    """Make the writer's step 3, the root attrs update with the commit record, raise `error`: a kill at the
    last step of a commit."""
    import zarr

    real_update = zarr.core.attributes.Attributes.update

    def failing_update(self, d):
        if "commit" in d:
            raise error
        real_update(self, d)

    monkeypatch.setattr(zarr.core.attributes.Attributes, "update", failing_update)
