"""Datasets of other lines: .json track files as variants, the procedural family, the per-episode track
facts, and datasets of older configs and stores that must read (and fingerprint) as before."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from collect import DatasetError, keys, open_dataset
from collect.cli import main as collect_main
from collect.config import CollectConfig, plan_episodes
from collect.inspect import format_summary, summarize
from robot import FamilyConfig, Track, make_track
from tests.collect.conftest import assert_same_arrays, make_fake

STEPS = 50


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]


def _tree_state(path: Path) -> list:
    return sorted((str(p.relative_to(path)), p.stat().st_mtime_ns) for p in path.rglob("*") if p.is_file())


def _narrow_stadium(path: Path, width_m: float = 0.015) -> dict:
    """A track file: the base stadium painted `width_m` wide, still named "base" inside (the variant, and
    its track, take the file stem nonetheless)."""
    data = make_track("base").to_dict()
    for line in data["lines"]:
        line["width_m"] = width_m
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return data


def _args(out: Path, variants: str, episodes: int = 2, *extra: str) -> list[str]:
    return ["--out", str(out), "--variants", variants, "--episodes", str(episodes), "--steps", str(STEPS),
            "--seed", "4", "--workers", "0", "--no-progress", *extra]


@pytest.fixture(scope="module")
def json_dataset(tmp_path_factory) -> tuple[Path, Path, dict]:
    """base, a .json variant (`narrow`) and junction, 2 episodes each; returns (store, file, its JSON)."""
    root = tmp_path_factory.mktemp("json")
    track_path = root / "tracks" / "narrow.json"
    data = _narrow_stadium(track_path)
    out = root / "lt.zarr"
    assert collect_main(_args(out, f"base,{track_path},junction")) == 0
    return out, track_path, data


def test_json_variants_record_beside_the_built_in_ones(json_dataset):
    out, _, data = json_dataset
    ds = open_dataset(out)
    assert ds.variants == ["base", "narrow", "junction"] and ds.num_episodes == 6
    info = [ds.episode_info(e) for e in range(ds.num_episodes)]
    assert [i["variant"] for i in info] == ["base", "narrow", "junction"] * 2
    assert {i["track"] for i in info if i["variant"] == "narrow"} == {"narrow"}
    # The worker drove the file's track: its episodes see and record the narrower line.
    widths = {i["variant"]: i[keys.LINE_WIDTH] for i in info}
    assert widths == {"base": 0.025, "narrow": 0.015, "junction": 0.025}
    base, narrow = ds.episode(0)[keys.IMAGE], ds.episode(1)[keys.IMAGE]
    assert narrow.sum() < base.sum()
    config = ds.runs[0]["config"]
    assert config["variants"] == ["base", "narrow", "junction"] and config["track_files"] == {"narrow": data}
    assert "family" not in config  # no procedural variant


def test_a_json_variant_needs_only_the_dataset_afterwards(json_dataset, tmp_path):
    out, track_path, data = json_dataset
    copy = tmp_path / "lt.zarr"
    shutil.copytree(out, copy)
    moved = tmp_path / "elsewhere.json"
    shutil.copy(track_path, moved)
    track_path.unlink()  # the user's file is gone
    try:
        ds = open_dataset(copy)
        assert ds.track_file("narrow") == data
        track = Track.from_dict(ds.track_file("narrow"), source="narrow")
        np.testing.assert_array_equal(track.line("main").points_m, make_track("base").line("main").points_m)
        with pytest.raises(KeyError, match="not a .json variant"):
            ds.track_file("base")
        # A worker records an episode of it again from the stored copy alone, bit for bit.
        from collect.record import close_envs, record_episode

        task = plan_episodes(ds.runs)[1]
        assert task.variant == "narrow" and json.loads(task.track_file) == data
        record = record_episode(task)
        close_envs()
        for key, value in record.data.items():
            np.testing.assert_array_equal(value, ds.episode(1)[key], err_msg=key)
    finally:
        shutil.copy(moved, track_path)


def test_a_changed_track_file_is_refused_on_resume_and_append(json_dataset, tmp_path, capsys):
    out, _, _ = json_dataset
    copy = tmp_path / "lt.zarr"
    shutil.copytree(out, copy)
    edited = tmp_path / "narrow.json"
    _narrow_stadium(edited, width_m=0.02)
    before = _tree_state(copy)
    for extra in ([], ["--append"]):
        assert collect_main(_args(copy, f"base,{edited},junction", 3, *extra)) == 2
        lines = _error_lines(capsys.readouterr().err)
        assert len(lines) == 1 and "track file of variant 'narrow' changed" in lines[0], lines
    assert _tree_state(copy) == before
    # The same content under another path is the same variant: resuming it is fine.
    _narrow_stadium(edited, width_m=0.015)
    assert collect_main(_args(copy, f"base,{edited},junction", 2)) == 0
    assert "recorded now: 0 episodes" in capsys.readouterr().out


def test_bad_track_files_are_one_line_errors_before_anything_is_written(tmp_path, capsys):
    (tmp_path / "broken.json").write_text("{not json")
    (tmp_path / "empty.json").write_text(json.dumps({"lines": []}))
    (tmp_path / "nan.json").write_text('{"lines": [{"points": [[0, 0], [1, NaN]]}]}')
    for sub in ("a", "b"):
        _narrow_stadium(tmp_path / sub / "twin.json")
    _narrow_stadium(tmp_path / "base.json")
    cases = [
        (f"base,{tmp_path / 'missing.json'}", "missing.json: track file not found"),
        (f"{tmp_path / 'broken.json'}", "broken.json: not valid JSON"),
        (f"{tmp_path / 'empty.json'}", "'lines' must be a non-empty list"),
        (f"{tmp_path / 'nan.json'}", "NaN is not a number JSON allows"),
        (f"{tmp_path / 'a' / 'twin.json'},{tmp_path / 'b' / 'twin.json'}", "two track files named 'twin'"),
        (f"{tmp_path / 'base.json'}", "the name of a built-in track"),
    ]
    out = tmp_path / "x.zarr"
    for variants, expected in cases:
        assert collect_main(_args(out, variants)) == 2
        lines = _error_lines(capsys.readouterr().err)
        assert len(lines) == 1 and lines[0].startswith("linetracer-collect: error: ") and expected in lines[0], lines
    assert collect_main(_args(out, "base", 2, "--family.width-m", "0.02", "0.02")) == 2
    assert "no procedural variant" in capsys.readouterr().err
    assert not out.exists()


# --- the procedural family --------------------------------------------------------------------
SOLID_2CM = ("--family.width-m", "0.02", "0.02", "--family.dash-probability", "0")


@pytest.fixture(scope="module")
def procedural_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("procedural") / "lt.zarr"
    assert collect_main(_args(out, "base,procedural", 3, *SOLID_2CM)) == 0
    return out


def test_procedural_episodes_record_what_their_tracks_draw(procedural_dataset):
    ds = open_dataset(procedural_dataset)
    family = FamilyConfig(width_m=(0.02, 0.02), dash_probability=0.0)
    assert ds.runs[0]["config"]["family"] == family.to_dict()
    info = [ds.episode_info(e) for e in range(ds.num_episodes) if ds.episode_info(e)["variant"] == "procedural"]
    assert len(info) == 3 and len({i["track_seed"] for i in info}) == 3 and min(i["track_seed"] for i in info) >= 0
    for i in info:
        drawn = make_track("procedural", seed=i["track_seed"], family=family).drawn
        assert i[keys.LINE_WIDTH] == 0.02 and i[keys.DASH_ON] == i[keys.DASH_OFF] == 0.0
        assert i[keys.FORKS] == drawn["forks"] and i[keys.CROSSINGS] == drawn["crossings"]
        assert i[keys.MIN_RADIUS] == pytest.approx(drawn["min_radius_m"], rel=1e-6)
    summary = summarize(ds)
    facts = summary["variants"]["procedural"]["track_facts"]
    assert facts[keys.LINE_WIDTH] == [0.02, 0.02] and summary["variants"]["procedural"]["dashed_episodes"] == 0
    assert "min radius m" in format_summary(summary)


def test_procedural_seeds_do_not_depend_on_the_worker_count(procedural_dataset, tmp_path):
    for workers in (1, 2):
        out = tmp_path / f"w{workers}.zarr"
        args = _args(out, "base,procedural", 3, *SOLID_2CM)
        args[args.index("--workers") + 1] = str(workers)
        assert collect_main(args) == 0
        assert_same_arrays(out, procedural_dataset)
        assert open_dataset(out).fingerprint() == open_dataset(procedural_dataset).fingerprint()


def test_another_family_is_another_config(tmp_path):
    path = tmp_path / "fake.zarr"
    make_fake(path, variants="base,procedural")
    with pytest.raises(DatasetError, match=r"family\.width_m: \[0\.012, 0\.04\] in the dataset, \[0\.02, 0\.02\]"):
        make_fake(path, variants="base,procedural", family=FamilyConfig(width_m=(0.02, 0.02)))
    make_fake(path, variants="base,procedural", family=FamilyConfig(width_m=(0.02, 0.02)), append=True)
    assert len(open_dataset(path).runs) == 2


# --- datasets of older configs and stores -----------------------------------------------------
def test_a_config_of_before_is_stored_and_fingerprinted_as_before(shared_fake):
    """What keeps an old config's fingerprint: its dataset config gains no keys, the vocabularies start
    from the schema-1 names (not robot.TRACK_NAMES, which now lists procedural), and the fingerprint
    leaves the track facts out (see the next test). A changed controller or simulator default still
    changes it, as it should."""
    ds = open_dataset(shared_fake)
    config = ds.runs[0]["config"]
    assert set(config) == {"variants", "episodes", "steps", "seed", "start", "track_seed", "explore",
                           "lost_line_timeout_s", "controller", "sim"}
    assert ds.vocab[keys.VOCAB_VARIANT] == ds.vocab[keys.VOCAB_TRACK] == list(keys.INITIAL_TRACK_VOCAB)
    assert "procedural" not in keys.INITIAL_TRACK_VOCAB


def test_a_store_without_track_facts_reads_and_gains_them_when_appended_to(fake_dataset):
    before = open_dataset(fake_dataset)
    for key in keys.TRACK_FACT_SPECS:  # as a store written before they existed
        shutil.rmtree(fake_dataset / keys.META_GROUP / key)
    old = open_dataset(fake_dataset)
    assert not set(keys.TRACK_FACT_SPECS) & set(old.meta) and keys.LINE_WIDTH not in old.episode_info(0)
    assert old.fingerprint() == before.fingerprint()
    assert "track_facts" not in summarize(old)["variants"]["base"] and "min radius" not in format_summary(summarize(old))
    make_fake(fake_dataset, episodes=4, append=True)
    grown = open_dataset(fake_dataset)
    assert grown.num_episodes == 12
    assert np.isnan(grown.meta[keys.LINE_WIDTH][:9]).all() and (grown.meta[keys.FORKS][:9] == -1).all()
    assert summarize(grown)["variants"]["base"]["track_fact_episodes"] == 0  # the fake recorder knows no tracks


def test_the_facts_of_the_built_in_tracks():
    from collect.config import track_facts

    facts = {name: track_facts(make_track(name)) for name in ("base", "junction", "random")}
    assert facts["base"][keys.MIN_RADIUS] == pytest.approx(0.4)  # the stadium's end arcs
    assert facts["junction"][keys.FORKS] == 2 and facts["base"][keys.FORKS] == 0
    assert facts["random"][keys.DASH_ON] in (0.0, 0.06)
    assert all(f[keys.LINE_WIDTH] == 0.025 and f[keys.CROSSINGS] == 0 for f in facts.values())


def test_a_procedural_config_plans_a_track_seed_per_episode(tmp_path):
    cfg = CollectConfig(out=str(tmp_path / "x"), variants="procedural,base", episodes=3, workers=0)
    tasks = plan_episodes([{"config": cfg.dataset_config()}])
    seeds = [t.track_seed for t in tasks if t.variant == "procedural"]
    assert len(set(seeds)) == 3 and all(t.family == FamilyConfig() for t in tasks if t.variant == "procedural")
    assert all(t.track_seed == -1 and t.family is None for t in tasks if t.variant == "base")
    fixed = CollectConfig(out=str(tmp_path / "x"), variants="procedural", episodes=2, track_seed=9, workers=0)
    assert {t.track_seed for t in plan_episodes([{"config": fixed.dataset_config()}])} == {9}
