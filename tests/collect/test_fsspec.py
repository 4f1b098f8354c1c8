"""Datasets at fsspec URLs (memory://, file://): collecting, resuming and overwriting give the arrays a
local store holds; the root zarr.json is the last object written on creation and on every commit."""

import fsspec
import pytest
import zarr
from fsspec.implementations.memory import MemoryFileSystem

from collect import DatasetError, open_dataset, run
from collect.store import url_fs
from collect.writer import StoreWriter
from tests.collect.conftest import assert_same_arrays, fail_commit_record, fake_config, make_fake
from tests.collect.fake import fake_record
from tests.collect.test_runner_failures import failing_third

ROOT = "/d.zarr/zarr.json"  # the root metadata object of memory://d.zarr


class Crash(Exception):
    pass


@pytest.fixture(autouse=True)
def _empty_memory_filesystem():
    fs = fsspec.filesystem("memory")
    fs.store.clear()
    fs.pseudo_dirs[:] = [""]
    yield
    fs.store.clear()
    fs.pseudo_dirs[:] = [""]


@pytest.fixture(params=["memory", "file"])
def url(request, tmp_path) -> str:
    return "memory://d.zarr" if request.param == "memory" else f"file://{tmp_path}/d.zarr"


@pytest.fixture
def writes(monkeypatch) -> list[str]:
    """Every object written to the in-memory filesystem, in order."""
    log = []
    real = MemoryFileSystem.pipe_file

    def pipe_file(self, path, value, *args, **kwargs):
        log.append(path)
        return real(self, path, value, *args, **kwargs)

    monkeypatch.setattr(MemoryFileSystem, "pipe_file", pipe_file)
    return log


def _objects(url: str) -> list[str]:
    fs, root = url_fs(url)
    return sorted(name.removeprefix(root) for name in fs.find(root))


def test_a_collection_at_a_url_equals_a_local_one(url, shared_fake):
    summary = make_fake(url)
    assert summary["path"] == url and summary["episodes"] == 9 and summary["complete"]
    assert_same_arrays(shared_fake, url)
    ds = open_dataset(url)
    assert ds.path == url and repr(ds).startswith(f"Dataset({url!r}")
    assert ds.fingerprint() == open_dataset(shared_fake).fingerprint()
    assert make_fake(url)["recorded_now"]["episodes"] == 0  # complete: the same command does nothing


def test_an_interrupted_collection_at_a_url_resumes(url, shared_fake):
    with pytest.raises(RuntimeError, match="worker lost"):
        run(fake_config(url), recorder=failing_third)
    assert open_dataset(url).num_episodes == 2
    assert run(fake_config(url), recorder=fake_record)["recorded_now"]["episodes"] == 7
    assert_same_arrays(shared_fake, url)


def test_a_missing_or_corrupt_url_store_is_a_one_line_error(url):
    with pytest.raises(DatasetError, match="no dataset here") as err:
        open_dataset(url)
    assert str(err.value).startswith(f"{url}: ") and "\n" not in str(err.value)
    make_fake(url, episodes=1)
    fs, root = url_fs(url)
    fs.pipe_file(f"{root}/zarr.json", b"{ not json")
    with pytest.raises(DatasetError, match="corrupt store, unreadable root metadata") as err:
        open_dataset(url)
    assert str(err.value).startswith(f"{url}: ") and "\n" not in str(err.value)


def test_overwrite_replaces_a_url_store(url):
    make_fake(url, episodes=2)
    make_fake(url, episodes=1, steps=30, overwrite=True)
    ds = open_dataset(url)
    assert ds.num_episodes == 3 and len(ds.runs) == 1 and ds.runs[0]["config"]["steps"] == 30
    fresh = url.replace("d.zarr", "fresh.zarr")
    make_fake(fresh, episodes=1, steps=30)
    assert _objects(url) == _objects(fresh)  # nothing of the old store is left
    assert_same_arrays(fresh, url)


def test_a_url_holding_something_else_is_refused_and_kept(url):
    fs, root = url_fs(url)
    fs.pipe_file(f"{root}/notes.txt", b"keep me")
    with pytest.raises(DatasetError, match="not a zarr store"):
        open_dataset(url)
    with pytest.raises(DatasetError, match="not a zarr store"):
        make_fake(url)
    with pytest.raises(DatasetError, match="not a zarr store; refusing to overwrite"):
        make_fake(url, overwrite=True)
    assert fs.cat_file(f"{root}/notes.txt") == b"keep me"


def _root_written_last(written: list[str]) -> bool:
    """Whether the root zarr.json comes after every other object written (zarr may write it twice:
    `attrs.update` saves once per key)."""
    tail = written[written.index(ROOT):] if ROOT in written else []
    return bool(tail) and set(tail) == {ROOT} and len(written) > len(tail)


def test_the_root_metadata_is_written_last_on_creation_and_every_commit(monkeypatch, writes):
    bounds = []
    real_append = StoreWriter.append

    def append(self, records):
        start = len(writes)
        real_append(self, records)
        bounds.append((start, len(writes)))

    monkeypatch.setattr(StoreWriter, "append", append)
    make_fake("memory://d.zarr")
    assert _root_written_last(writes[: bounds[0][0]])  # creation
    assert len(bounds) == 9
    for start, end in bounds:
        assert _root_written_last(writes[start:end])


def test_a_creation_killed_before_its_root_metadata_is_redone(monkeypatch, writes, shared_fake):
    real = MemoryFileSystem.pipe_file

    def killed_at_root(self, path, value, *args, **kwargs):
        if path == ROOT:
            raise Crash
        return real(self, path, value, *args, **kwargs)

    monkeypatch.setattr(MemoryFileSystem, "pipe_file", killed_at_root)
    with pytest.raises(Crash):
        make_fake("memory://d.zarr")
    monkeypatch.undo()
    assert _objects("memory://d.zarr")  # the layout's objects, without a root zarr.json
    with pytest.raises(DatasetError, match="no zarr.json"):
        open_dataset("memory://d.zarr")
    make_fake("memory://d.zarr")
    assert_same_arrays(shared_fake, "memory://d.zarr")


def test_a_crash_before_a_url_commit_leaves_only_committed_episodes(monkeypatch, shared_fake):
    make_fake("memory://d.zarr", episodes=1)
    before = open_dataset("memory://d.zarr")
    fail_commit_record(monkeypatch, Crash)
    monkeypatch.setattr(StoreWriter, "trim", lambda self: None)  # a killed process cleans nothing up
    with pytest.raises(Crash):
        make_fake("memory://d.zarr", episodes=3, append=True)
    monkeypatch.undo()
    after = open_dataset("memory://d.zarr")
    assert after.num_episodes == 3 and after.fingerprint() == before.fingerprint()
    raw = zarr.open_group("memory://d.zarr", mode="r")
    assert raw["meta/seed"].shape[0] > 3  # the uncommitted episode's writes are there, not trusted
    make_fake("memory://d.zarr", episodes=3, append=True)
    assert_same_arrays(shared_fake, "memory://d.zarr")
    raw = zarr.open_group("memory://d.zarr", mode="r")
    assert raw["meta/episode_ends"].shape == (9,)
