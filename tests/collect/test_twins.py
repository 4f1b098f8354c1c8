"""Twin drives of the cue-delay task in a dataset (collect/twins.py): recorded with the drive, equal to a
drive of the twin floor, different only at the marks, onsets where the dataset says, a store without
twins as before they existed, and one-line refusals where a store and a config disagree."""

import json
import shutil
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from collect import DatasetError, keys, open_dataset, twin_arrays
from collect.cli import main as collect_main
from collect.config import plan_episodes
from collect.inspect import main as inspect_main
from collect.inspect import summarize
from collect.twins import cue_sides, events_per_delay
from envs import ControllerPolicy, LineTracerEnv, run_episode
from robot import make_track
from robot.cue import cue_controller_config, cue_sides as track_cue_sides, twin
from robot.view import FloorView
from tests.collect.conftest import make_fake

# Of seed 0's first cue episodes, 700 steps reach two to four pairs (measured with robot.view.mark_facts).
STEPS = 700


def _args(out: Path, variants: str, episodes: int = 2, *extra: str) -> list[str]:
    return ["--out", str(out), "--variants", variants, "--episodes", str(episodes), "--steps", str(STEPS),
            "--seed", "0", "--workers", "0", "--no-progress", *extra]


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]


@pytest.fixture(scope="module")
def cue_store(tmp_path_factory) -> Path:
    """cue_delay and base, 2 episodes each of STEPS steps, recorded by the command."""
    out = tmp_path_factory.mktemp("cue") / "cue.zarr"
    assert collect_main(_args(out, "cue_delay,base")) == 0
    return out


def _cue_episodes(ds) -> list[int]:
    return [e for e, v in enumerate(ds.episode_variants) if v == "cue_delay"]


def _track(ds, e: int):
    return make_track("cue_delay", ds.episode_info(e)["track_seed"])


def test_a_cue_store_records_twins_and_its_episodes_reach_pairs_of_every_kind(cue_store):
    ds = open_dataset(cue_store)
    assert ds.has_twins and set(keys.TWIN_DATA_SPECS) <= set(ds.data) and keys.CUE_SIDES in ds.meta
    for key, (tail, dtype) in keys.TWIN_DATA_SPECS.items():
        assert ds.data[key].shape == (ds.num_frames, *tail) and ds.data[key].dtype == dtype, key
    events = [ev for e in _cue_episodes(ds) for ev in ds.probe_events(e)]
    assert len(events) >= 4 and {ev.episode for ev in events} == set(_cue_episodes(ds))
    for ev in events:
        # Its cue is the pair's, and came into view (in the drive or the twin) at cue_onset.
        ep, track = ds.episode(ev.episode), _track(ds, ev.episode)
        probe = track.marks[ev.mark]
        cue = next(k for k, m in enumerate(track.marks) if m.pair == probe.pair and m.role == "cue")
        seen = (ep[keys.MARK_IMAGE] == cue).any(axis=(1, 2)) | (ep[keys.MARK_IMAGE_TWIN] == cue).any(axis=(1, 2))
        assert ev.cue_onset >= 1 and seen[ev.cue_onset] and not seen[ev.cue_onset - 1]
        assert ev.measured_delay_steps == ev.onset - ev.cue_onset
        # The nominal delay is at the cruising speed; each episode draws its own speed (measured over 12
        # one-lap episodes: 7-14 steps for D = 10, 76-119 for D = 100).
        assert 0.5 * ev.delay_steps <= ev.measured_delay_steps <= 2 * ev.delay_steps, ev
    config = ds.runs[0]["config"]
    assert config["cue_controller"]["ou_turn_std_rad_s"] == cue_controller_config(True).ou_turn_std_rad_s
    assert config["controller"]["ou_turn_std_rad_s"] != config["cue_controller"]["ou_turn_std_rad_s"]
    for e in _cue_episodes(ds):  # each episode its own layout, on its track's default sides
        track = _track(ds, e)
        mask = ds.episode_info(e)[keys.CUE_SIDES]
        assert cue_sides(mask, len(track_cue_sides(track))) == track_cue_sides(track)
    seeds = [ds.episode_info(e)["track_seed"] for e in _cue_episodes(ds)]
    assert len(set(seeds)) == len(seeds)


def test_the_twin_is_a_drive_of_the_twin_floor_with_the_same_actions(cue_store, tmp_path):
    """Drive the twin track itself, as the recorder drove the episode's, and compare."""
    ds = open_dataset(cue_store)
    e = _cue_episodes(ds)[0]
    task = plan_episodes(ds.runs)[e]
    path = tmp_path / "twin.json"
    path.write_text(json.dumps(twin(_track(ds, e)).to_dict()))
    env = LineTracerEnv(track=path)
    frames, actions = [], []
    try:
        policy = ControllerPolicy(env, seed=task.controller_seed, config=cue_controller_config(task.explore))
        run_episode(env, policy, task.steps, seed=task.seed, policy_seed=task.controller_seed,
                    on_step=lambda k, obs, info, act, nxt: (frames.append(obs["image"]), actions.append(nxt["command"])))
    finally:
        env.close()
    ep = ds.episode(e)
    np.testing.assert_array_equal(np.array(actions), ep[keys.ACTION])
    np.testing.assert_array_equal(np.array(frames), ep[keys.IMAGE_TWIN])
    assert (ep[keys.IMAGE_TWIN] != ep[keys.IMAGE]).any()


def test_twin_frames_differ_from_the_drive_only_at_mark_pixels(cue_store):
    ds = open_dataset(cue_store)
    for e in _cue_episodes(ds):
        ep = ds.episode(e)
        differs = ep[keys.IMAGE] != ep[keys.IMAGE_TWIN]
        at_marks = (ep[keys.MARK_IMAGE] >= 0) | (ep[keys.MARK_IMAGE_TWIN] >= 0)
        assert differs.any() and not (differs & ~at_marks).any()
        # At a mark pixel the frame is line (1) exactly where the mark is the drive's, in either frame.
        np.testing.assert_array_equal(ep[keys.IMAGE][ep[keys.MARK_IMAGE] >= 0], 1)
        np.testing.assert_array_equal(ep[keys.IMAGE_TWIN][ep[keys.MARK_IMAGE_TWIN] >= 0], 1)
        only_twin = (ep[keys.MARK_IMAGE_TWIN] >= 0) & (ep[keys.MARK_IMAGE] < 0)
        np.testing.assert_array_equal(ep[keys.IMAGE][only_twin], 0)


def test_the_floors_read_at_the_recorded_poses_give_the_recorded_frames(cue_store):
    ds = open_dataset(cue_store)
    for e in _cue_episodes(ds):
        ep, track = ds.episode(e), _track(ds, e)
        own, other = FloorView(track), FloorView(twin(track))
        np.testing.assert_array_equal(own.camera_frames(ep[keys.POSE]), ep[keys.IMAGE])
        np.testing.assert_array_equal(own.mark_images(ep[keys.POSE]), ep[keys.MARK_IMAGE])
        np.testing.assert_array_equal(other.camera_frames(ep[keys.POSE]), ep[keys.IMAGE_TWIN])
        np.testing.assert_array_equal(other.mark_images(ep[keys.POSE]), ep[keys.MARK_IMAGE_TWIN])


def test_a_marks_first_appearance_is_where_the_dataset_says(cue_store):
    ds = open_dataset(cue_store)
    checked = 0
    for e in _cue_episodes(ds):
        ep, track = ds.episode(e), _track(ds, e)
        mark, image = ep[keys.MARK], ep[keys.MARK_IMAGE]
        for k in np.flatnonzero(ep[keys.MARK_ONSET]).tolist():  # the drive's own onsets
            m = int(mark[k])
            assert not (image[k - 1] == m).any() and (image[k] == m).any()
            assert (ep[keys.IMAGE][k][image[k] == m] == 1).all()  # in the recorded frame
            facts = track.marks[m]
            assert (ep[keys.MARK_ROLE][k], ep[keys.MARK_PAIR][k], ep[keys.MARK_SIDE][k], ep[keys.MARK_DELAY][k]) == \
                (facts.role_index, facts.pair, facts.side, facts.delay_steps)
            checked += 1
        for ev in ds.probe_events(e):  # an event's onset: the first frame either drive sees its probe
            seen = [(image[ev.onset] == ev.mark).any(), (ep[keys.MARK_IMAGE_TWIN][ev.onset] == ev.mark).any()]
            assert any(seen)
            assert not (image[ev.onset - 1] == ev.mark).any() and not (ep[keys.MARK_IMAGE_TWIN][ev.onset - 1] == ev.mark).any()
            frame = ep[keys.IMAGE][ev.onset] if seen[0] else ep[keys.IMAGE_TWIN][ev.onset]
            where = image[ev.onset] if seen[0] else ep[keys.MARK_IMAGE_TWIN][ev.onset]
            assert (frame[where == ev.mark] == 1).all()
            assert track.marks[ev.mark].role == "probe" and track.marks[ev.mark].delay_steps == ev.delay_steps
    assert checked >= 8


def test_episodes_without_marks_in_a_twin_store_are_their_own_twins(cue_store):
    ds = open_dataset(cue_store)
    for e in (e for e, v in enumerate(ds.episode_variants) if v == "base"):
        ep = ds.episode(e)
        np.testing.assert_array_equal(ep[keys.IMAGE_TWIN], ep[keys.IMAGE])
        for key in (keys.MARK_IMAGE, keys.MARK_IMAGE_TWIN, keys.MARK, keys.MARK_ROLE, keys.MARK_PAIR, keys.MARK_DELAY):
            assert (ep[key] == -1).all(), key
        assert (ep[keys.MARK_SIDE] == 0).all() and not ep[keys.MARK_ONSET].any()
        assert ds.episode_info(e)[keys.CUE_SIDES] == keys.NO_CUE_SIDES and ds.probe_events(e) == []


def test_twin_arrays_are_what_the_memory_measure_takes(cue_store):
    memory = pytest.importorskip("report.memory")
    ds = open_dataset(cue_store)
    arrays = twin_arrays(ds)
    assert arrays.episodes.tolist() == _cue_episodes(ds) and arrays.frames.shape == (2, STEPS, *keys.IMAGE_SHAPE)
    for row, e in enumerate(arrays.episodes.tolist()):
        np.testing.assert_array_equal(arrays.twin_frames[row], ds.episode(e)[keys.IMAGE_TWIN])
        assert [(ev.onset, ev.mark) for ev in arrays.events if ev.episode == row] == \
            [(ev.onset, ev.mark) for ev in ds.probe_events(e)]
    shared = [f.name for f in fields(memory.Event)]
    events = [memory.Event(**{name: getattr(ev, name) for name in shared}) for ev in arrays.events]
    twins = memory.TwinEpisodes(frames=arrays.frames, twin_frames=arrays.twin_frames, actions=arrays.actions,
                                marks=arrays.marks, twin_marks=arrays.twin_marks, events=events)
    assert len(twins.events) == len(arrays.events) > 0
    short = twin_arrays(ds, length=300)
    assert short.frames.shape[1] == 300 and all(ev.onset < 300 for ev in short.events)
    with pytest.raises(ValueError, match="length"):
        twin_arrays(ds, length=STEPS + 1)


def test_inspect_says_whether_a_store_has_twins_and_verify_checks_them(cue_store, tmp_path, capsys):
    summary = summarize(open_dataset(cue_store))
    counts = events_per_delay(ev for e in range(4) for ev in open_dataset(cue_store).probe_events(e))
    assert summary["twins"] == {"episodes": 2, "probe_events": {str(d): n for d, n in counts.items()}}
    assert inspect_main([str(cue_store), "--verify"]) == 0
    out = capsys.readouterr().out
    assert "twins: recorded; probe onsets in 2 episodes" in out and "every value as the layout says" in out
    # A twin frame changed off the marks, and a mark id below -1: each named, exit status 2.
    for key, damage in ((keys.IMAGE_TWIN, "off_marks"), (keys.MARK_IMAGE, "range")):
        copy = tmp_path / f"{damage}.zarr"
        shutil.copytree(cue_store, copy)
        import zarr

        arr = zarr.open_array(str(copy / keys.DATA_GROUP / key), mode="r+")
        if damage == "off_marks":
            marks = np.asarray(zarr.open_array(str(copy / keys.DATA_GROUP / keys.MARK_IMAGE))[10])
            twin_marks = np.asarray(zarr.open_array(str(copy / keys.DATA_GROUP / keys.MARK_IMAGE_TWIN))[10])
            frame = np.asarray(arr[10])
            r, c = np.argwhere((marks < 0) & (twin_marks < 0))[0]
            frame[r, c] ^= 1
            arr[10] = frame
        else:
            arr[STEPS + 5] = np.full(keys.IMAGE_SHAPE, -3, dtype=np.int16)  # episode 1
        assert inspect_main([str(copy), "--verify"]) == 2
        line = _error_lines(capsys.readouterr().err)
        assert len(line) == 1 and "corrupt episode(s): " + ("0" if damage == "off_marks" else "1") in line[0], line


# --- stores without twins, and stores and configs that disagree --------------------------------------
# The fingerprint of the fake dataset (tests/collect/conftest.py's make_fake defaults) as it was before the
# twin arrays existed: a store that records no twins must hash as it did. (A change to a controller or
# simulator default changes it legitimately; then re-pin it from the code before the change.)
FAKE_FINGERPRINT = "203567846aa04914cf544d29dc17c8ffe9144eed4e6922ccf9bec8a471168195"
LAYOUT_BEFORE_TWINS = {
    "data": {"observation.image", "observation.line_sensors", "observation.wheel_velocity", "observation.pose", "action",
             "timestamp", "episode_index", "frame_index", "label.line", "label.junction", "label.at_fork",
             "label.branch_choice", "label.cross_track_m", "label.line_lost"},
    "meta": {"episode_ends", "variant", "seed", "track", "track_seed", "lap_completed", "laps", "line_losses", "run",
             "line_width_m", "dash_on_m", "dash_off_m", "min_radius_m", "forks", "crossings"},
}


def test_a_store_without_twins_is_what_it_was_before_they_existed(shared_fake):
    ds = open_dataset(shared_fake)
    assert not ds.has_twins and ds.probe_events(0) == [] and keys.CUE_SIDES not in ds.episode_info(0)
    assert {"data": set(ds.data), "meta": set(ds.meta)} == LAYOUT_BEFORE_TWINS
    assert {p.name for p in (shared_fake / "data").iterdir() if p.is_dir()} == LAYOUT_BEFORE_TWINS["data"]
    assert ds.fingerprint() == FAKE_FINGERPRINT
    assert summarize(ds)["twins"] is None
    with pytest.raises(ValueError, match="records no twins"):
        twin_arrays(ds)


def test_cue_episodes_into_a_store_without_twins_are_a_one_line_refusal(fake_dataset, capsys):
    before = sorted((str(p), p.stat().st_mtime_ns) for p in fake_dataset.rglob("*") if p.is_file())
    args = ["--out", str(fake_dataset), "--variants", "cue_delay", "--episodes", "1", "--steps", "40", "--seed", "5",
            "--workers", "0", "--no-progress"]
    for extra in (["--append"], []):
        assert collect_main(args + extra) == 2
        lines = _error_lines(capsys.readouterr().err)
        assert len(lines) == 1 and "records no twin drives" in lines[0], lines
    assert sorted((str(p), p.stat().st_mtime_ns) for p in fake_dataset.rglob("*") if p.is_file()) == before


def test_resuming_a_cue_run_in_a_store_that_lost_its_twins_is_refused(tmp_path, capsys):
    path = tmp_path / "fake.zarr"
    make_fake(path, variants="base,cue_delay", episodes=1)  # the fake recorder records no twins: all "own"
    ds = open_dataset(path)
    assert ds.has_twins and (ds.data[keys.MARK] == -1).all()
    np.testing.assert_array_equal(ds.data[keys.IMAGE_TWIN], ds.data[keys.IMAGE])
    shutil.rmtree(path / keys.DATA_GROUP / keys.MARK)  # one twin array gone: a corrupt store
    with pytest.raises(DatasetError, match=f"records twins but array data/{keys.MARK} is missing"):
        open_dataset(path)
    for name in keys.TWIN_DATA_SPECS:
        shutil.rmtree(path / keys.DATA_GROUP / name, ignore_errors=True)
    shutil.rmtree(path / keys.META_GROUP / keys.CUE_SIDES)
    assert not open_dataset(path).has_twins  # none left: a store without twins, which reads
    with pytest.raises(DatasetError, match="records no twin drives"):
        make_fake(path, variants="base,cue_delay", episodes=2, append=True)


def test_a_base_run_appended_to_a_twin_store_gets_its_own_frames_as_twins(tmp_path):
    path = tmp_path / "fake.zarr"
    make_fake(path, variants="cue_delay", episodes=1)
    make_fake(path, variants="base,junction", episodes=1, append=True)
    ds = open_dataset(path)
    assert ds.has_twins and ds.num_episodes == 3 and len(ds.runs) == 2
    np.testing.assert_array_equal(ds.data[keys.IMAGE_TWIN], ds.data[keys.IMAGE])
    assert "cue" not in ds.runs[1]["config"] and "cue" in ds.runs[0]["config"]
