"""`linetracer-bench generalise` on a tiny budget: the suite's tracks are real, drivable and scored."""

import json

import numpy as np

from bench.generalise import GeneraliseConfig, run, suite_tracks
from robot import rasterize
from robot.family import turn_radii_m


def test_suite_tracks_are_the_kinds_they_are_named_for():
    tracks = {t.name: t for t in suite_tracks()}
    assert tracks["thin_1.5cm"].width_m == 0.015 and tracks["wide_4cm"].width_m == 0.04
    assert tracks["dashed_4on_3off"].lines[0].dash_m == (0.04, 0.03)
    hairpin = turn_radii_m(tracks["hairpin_0.3m"].lines[0].points_m)
    curved = hairpin[hairpin < 1.0]  # the half circles
    assert abs(np.median(curved) - 0.3) < 0.02 and len(curved) > 100  # 0.3 m hairpins
    concave = tracks["concave"].lines[0].points_m
    d = np.diff(np.vstack([concave, concave[:1]]), axis=0)
    e = np.roll(d, -1, axis=0)
    turns = d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0]  # signed turn at each vertex
    assert (turns > 0).any() and (turns < 0).any()  # it turns both ways: concave
    for track in tracks.values():
        # No vertex turns tighter than the wiggle riding a curve (0.26 m; the controller follows 0.3 m turns).
        assert turn_radii_m(track.lines[0].points_m).min() >= 0.25
        rasterize(track)


def test_generalise_drives_every_track_and_scores_against_copy_last(tmp_path):
    rows = run(GeneraliseConfig(out=tmp_path, steps=40, procedural=False))
    assert [r["track"] for r in rows] == [t.name for t in suite_tracks()]
    for r in rows:
        assert r["steps"] == 40 and r["copy_last_mse"] >= 0
        assert r["ratio_soft"] == r["mse_soft"] / r["copy_last_mse"] or r["copy_last_mse"] == 0
    saved = json.loads((tmp_path / "generalise.json").read_text())
    assert len(saved["rows"]) == len(rows)
    assert (tmp_path / "generalise.md").read_text().count("|") > 10
    assert all((tmp_path / f"{t.name}.json").is_file() for t in suite_tracks())
