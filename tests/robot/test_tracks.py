import json

import numpy as np
import pytest

from robot import TRACK_NAMES, Track, TrackError, load_track_json, make_track, rasterize
from robot.tracks import VARIANT_REGION


def test_builtin_tracks_exist_and_base_passes_the_paper_point():
    for name in TRACK_NAMES:
        track = make_track(name, seed=1)
        assert track.name == name
    base = make_track("base")
    _, _, distance = base.nearest(np.array([0.0, 0.5]))
    assert abs(distance) < 1e-9
    x0, y0, x1, y1 = base.bounds_m(margin_m=0)
    assert 2.0 < x1 - x0 < 6.0  # "a few metres across"


def test_unknown_track_name_lists_valid_ones():
    with pytest.raises(ValueError, match="base, variant1"):
        make_track("nope")


def _painted(track):
    return rasterize(track, res_m=0.005, margin_m=1.0)


def test_variants_differ_from_base_only_inside_the_region():
    base = _painted(make_track("base"))
    (rx0, rx1), (ry0, ry1) = VARIANT_REGION.x_range_m, VARIANT_REGION.y_range_m
    for name in ("variant1", "variant2", "variant3"):
        painted = _painted(make_track(name))
        # A variant bends only the top straight, so its lowest and leftmost points, and with them the
        # raster's origin and width, are the base's; only its height may differ (variant1 bulges up).
        assert painted.origin_m == base.origin_m, name
        assert painted.cells.shape[1] == base.cells.shape[1], name
        rows = max(painted.cells.shape[0], base.cells.shape[0])
        a = np.zeros((rows, base.cells.shape[1]), dtype=bool)  # both grids, cell for cell, padded upwards
        b = np.zeros_like(a)
        a[: painted.cells.shape[0]] = painted.cells
        b[: base.cells.shape[0]] = base.cells
        ys, xs = np.mgrid[0:rows, 0 : a.shape[1]]
        x = base.origin_m[0] + (xs + 0.5) * base.res_m
        y = base.origin_m[1] + (ys + 0.5) * base.res_m
        inside = (x >= rx0) & (x <= rx1) & (y >= ry0) & (y <= ry1)
        differ = a != b
        assert differ[inside].sum() > 100, name
        assert differ[~inside].sum() == 0, name


def test_line_width_in_the_raster():
    track = make_track("base")
    raster = rasterize(track, res_m=0.001)
    # A column across the bottom straight (y = 0.5) at x = -1: 25 cells of 1 mm are line.
    ix = int((-1.0 - raster.origin_m[0]) / raster.res_m)
    below = int((0.9 - raster.origin_m[1]) / raster.res_m)  # under the top straight
    assert raster.cells[:below, ix].sum() in (25, 26)


def test_random_tracks_repeat_by_seed_and_differ_across_seeds():
    a, b, c = make_track("random", seed=7), make_track("random", seed=7), make_track("random", seed=8)
    np.testing.assert_array_equal(a.lines[0].points_m, b.lines[0].points_m)
    assert a.lines[0].points_m.shape != c.lines[0].points_m.shape or not np.allclose(
        a.lines[0].points_m, c.lines[0].points_m
    )


def test_junction_track_labels():
    track = make_track("junction")
    assert set(track.line_names()) == {"main", "loop_right", "loop_left"}
    fork = track.junctions[0]
    assert track.locate(np.array(fork.center_m)).junction == fork.name
    assert track.locate(np.array([-0.8, 0.28])).line == "loop_right"
    assert track.locate(np.array([-0.8, 0.5])).junction == ""


def test_json_round_trip(tmp_path):
    track = make_track("junction")
    path = tmp_path / "t.json"
    path.write_text(json.dumps(track.to_dict()))
    loaded = load_track_json(path)
    assert loaded.line_names() == track.line_names()
    for a, b in zip(loaded.lines, track.lines):
        np.testing.assert_allclose(a.points_m, b.points_m)
    assert loaded.start_pose == pytest.approx(track.start_pose)


@pytest.mark.parametrize(
    "content,message",
    [
        ("{not json", "not valid JSON"),
        (json.dumps({"lines": [{"points": [[0, 0]]}]}), "at least 2 points"),
        (json.dumps({"lines": [{"points": [[0, 0], [float("nan"), 1]]}]}), "NaN"),
        (json.dumps({"width_m": 0.02, "lines": [{"points": [[0, 0], [1, 0]], "width_m": 0.05}]}), "contradicts"),
        (json.dumps({"lines": []}), "non-empty"),
        (json.dumps([1, 2]), "JSON object"),
    ],
)
def test_bad_track_files_get_one_line_errors(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(TrackError, match=message) as err:
        load_track_json(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_missing_track_file(tmp_path):
    with pytest.raises(TrackError, match="not found"):
        load_track_json(tmp_path / "missing.json")


def test_track_rejects_duplicate_line_names():
    pts = np.array([[0.0, 0.0], [1.0, 0.0]])
    from robot import Line

    with pytest.raises(TrackError, match="repeat"):
        Track("t", (Line("a", pts), Line("a", pts)), start_pose=(0, 0, 0))
