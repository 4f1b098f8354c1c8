"""Crash safety of the store: partial writes are invisible and cut back on resume; corrupt stores are
reported by path; nothing written is ever damaged by an error."""

import json
import shutil

import numpy as np
import pytest
import zarr

from collect import DatasetError, keys, open_dataset
from collect.writer import StoreWriter
from tests.collect.conftest import assert_same_arrays, fail_commit_record, fake_config, make_fake


def _tree_state(path):
    """(relative path, size, mtime) of every file, to show nothing was touched."""
    return sorted(
        (str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns) for p in path.rglob("*") if p.is_file()
    )


class Crash(Exception):
    pass


@pytest.mark.parametrize("crash_at", ["data", "episode_ends", "commit"])
def test_a_crash_mid_commit_leaves_only_committed_episodes(tmp_path, monkeypatch, crash_at):
    reference = tmp_path / "reference.zarr"
    make_fake(reference)
    path = tmp_path / "crashed.zarr"
    make_fake(path, episodes=1)  # the first 3 episodes, committed
    before = open_dataset(path)

    calls = {"write": 0}
    real_write = StoreWriter._write_all

    def crashing_write(self, writes):
        calls["write"] += 1
        if crash_at == "data":  # half the arrays of the next episode written, then the kill
            items = list(writes.items())
            real_write(self, dict(items[: len(items) // 2]))
            raise Crash
        real_write(self, writes)
        if crash_at == "episode_ends" and calls["write"] == 2:
            raise Crash

    monkeypatch.setattr(StoreWriter, "_write_all", crashing_write)
    monkeypatch.setattr(StoreWriter, "trim", lambda self: None)  # a killed process cleans nothing up
    if crash_at == "commit":
        fail_commit_record(monkeypatch, Crash)
    with pytest.raises(Crash):
        make_fake(path, episodes=3, append=True)
    monkeypatch.undo()

    after = open_dataset(path)  # opens, holds exactly what was committed
    assert after.num_episodes == before.num_episodes == 3
    assert after.fingerprint() == before.fingerprint()
    raw = zarr.open_group(str(path), mode="r")
    grown = [n for n in ("data/observation.image", "meta/seed", "meta/episode_ends")
             if raw[n].shape[0] > (after.num_frames if n.startswith("data") else 3)]
    assert grown, "the crash should have left uncommitted writes behind"
    make_fake(path, episodes=3, append=True)  # resume: cut back, then record the rest
    assert_same_arrays(path, reference)
    raw = zarr.open_group(str(path), mode="r")
    assert raw["meta/episode_ends"].shape == (9,)
    assert raw["data/observation.image"].shape[0] == open_dataset(path).num_frames


def test_missing_array_is_reported_by_name_and_nothing_is_touched(fake_dataset, capsys):
    shutil.rmtree(fake_dataset / "data" / "action")
    state = _tree_state(fake_dataset)
    with pytest.raises(DatasetError, match=r"fake\.zarr: corrupt store, array data/action is missing"):
        open_dataset(fake_dataset)
    with pytest.raises(DatasetError, match="data/action is missing"):
        make_fake(fake_dataset, episodes=4, append=True)
    assert _tree_state(fake_dataset) == state


@pytest.mark.parametrize("damage", ["root_json", "commit", "chunk", "ends", "shape"])
def test_corrupt_stores_are_one_line_errors(fake_dataset, damage):
    if damage == "root_json":
        (fake_dataset / "zarr.json").write_text("{ not json")
        expected = "unreadable root metadata"
    elif damage == "commit":
        meta = json.loads((fake_dataset / "zarr.json").read_text())
        meta["attributes"]["commit"]["num_frames"] = 10**9
        (fake_dataset / "zarr.json").write_text(json.dumps(meta))
        expected = "holds .* entries but 1000000000 are committed"
    elif damage == "chunk":
        chunk = next((fake_dataset / "data" / "observation.image" / "c").rglob("*"))
        while chunk.is_dir():
            chunk = next(chunk.iterdir())
        chunk.write_bytes(b"garbage")
        expected = "cannot read data/observation.image"
    elif damage == "ends":
        arr = zarr.open_array(str(fake_dataset / "meta" / "episode_ends"), mode="r+")
        arr[1] = arr[0]
        expected = "episode_ends is not increasing"
    else:
        arr = zarr.open_array(str(fake_dataset / "data" / "action"), mode="r+")
        arr.resize((10, 2))
        expected = "data/action holds 10 entries"
    with pytest.raises(DatasetError, match=expected) as err:
        open_dataset(fake_dataset)
    message = str(err.value)
    assert message.startswith(str(fake_dataset)) and "\n" not in message


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(tmp_path / "nothing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="not a directory"):
        open_dataset(tmp_path / "file")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(DatasetError, match="no zarr.json"):
        open_dataset(other)
    with pytest.raises(DatasetError, match="other: not a zarr store"):
        make_fake(other)
    with pytest.raises(DatasetError, match="not a zarr store; refusing to overwrite"):
        make_fake(other, overwrite=True)
    assert (other / "notes.txt").read_text() == "keep me"
    plain = tmp_path / "plain.zarr"
    zarr.open_group(str(plain), mode="w")
    with pytest.raises(DatasetError, match="not a linetracer trajectory dataset"):
        open_dataset(plain)


def test_an_empty_directory_is_used_and_overwrite_replaces(tmp_path):
    path = tmp_path / "empty"
    path.mkdir()
    make_fake(path, episodes=1)
    assert open_dataset(path).num_episodes == 3
    make_fake(path, episodes=2, steps=30, overwrite=True)
    ds = open_dataset(path)
    assert ds.num_episodes == 6 and len(ds.runs) == 1 and ds.runs[0]["config"]["steps"] == 30
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp or trash left


def test_a_second_writer_is_refused_while_one_holds_the_store(fake_dataset):
    with StoreWriter.open(fake_dataset):
        with pytest.raises(DatasetError, match="another process is writing"):
            StoreWriter.open(fake_dataset)
    StoreWriter.open(fake_dataset).close()


def test_creation_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "new.zarr"

    def fail(*args, **kwargs):
        raise Crash

    monkeypatch.setattr(zarr.core.attributes.Attributes, "update", fail)
    with pytest.raises(Crash):
        make_fake(path)
    assert not path.exists() and not list(tmp_path.iterdir())


def test_stale_zarr_temp_files_are_dropped_on_resume(fake_dataset):
    partial = fake_dataset / "data" / "action" / "c" / "0.abc.partial"
    partial.parent.mkdir(parents=True, exist_ok=True)
    partial.write_bytes(b"half a chunk")
    make_fake(fake_dataset, episodes=4, append=True)
    assert not partial.exists()
    assert open_dataset(fake_dataset).num_episodes == 12


def test_writer_refuses_out_of_order_and_malformed_episodes(fake_dataset):
    from tests.collect.fake import fake_record
    from collect.config import plan_episodes

    with StoreWriter.open(fake_dataset) as writer:
        tasks = plan_episodes([{"config": {**fake_config(fake_dataset, episodes=5).dataset_config()}}])
        record = fake_record(tasks[10])
        with pytest.raises(ValueError, match="out of order"):
            writer.append(record)
        record = fake_record(tasks[9])
        record.data[keys.IMAGE] = record.data[keys.IMAGE].astype(np.float32)
        with pytest.raises(ValueError, match="observation.image is float32"):
            writer.append(record)
    assert open_dataset(fake_dataset).num_episodes == 9
