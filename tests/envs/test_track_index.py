"""The grid index must give exactly `Track.nearest`'s answers, branches and the main-line rule included."""

import numpy as np
import pytest

from envs.track_index import SegmentGrid, TrackIndex
from robot import TRACK_NAMES, Track, make_track


def _probe_points(track: Track, rng: np.random.Generator) -> np.ndarray:
    """(N, 2): on the lines, near them (the car's case), and anywhere in the arena (the lost car's)."""
    x0, y0, x1, y1 = track.bounds_m()
    parts = [np.column_stack([rng.uniform(x0, x1, 150), rng.uniform(y0, y1, 150)])]
    for line in track.lines:
        v = line.vertices_m
        k = rng.integers(0, len(v) - 1, 150)
        u = rng.uniform(0, 1, (150, 1))
        on_line = v[k] + u * (v[k + 1] - v[k])
        parts += [on_line, on_line + rng.normal(0, 0.03, on_line.shape), v[k]]
    return np.vstack(parts)


@pytest.mark.parametrize("name", TRACK_NAMES)
def test_index_matches_track_nearest(name: str) -> None:
    track = make_track(name, seed=3)
    index = TrackIndex(track)
    main_only = Track("main_only", (track.line(track.main_line),), track.start_pose)
    rng = np.random.default_rng(0)
    for x, y in _probe_points(track, rng).tolist():
        line, s, signed, main_s = index.locate(x, y)
        want_line, want_s, want_signed = track.nearest((x, y))
        assert line == want_line, (name, x, y)
        assert s == pytest.approx(want_s, abs=1e-9)
        assert signed == pytest.approx(want_signed, abs=1e-12)
        assert main_s == pytest.approx(main_only.nearest((x, y))[1], abs=1e-9)


def test_junction_branch_counts_as_main_only_while_it_overlaps() -> None:
    track = make_track("junction")
    index = TrackIndex(track)
    names = track.line_names()
    half_width = track.line("main").width_m / 2
    loop = track.line("loop_right").vertices_m  # leaves the bottom straight y = y_main southwards
    y_main = loop[0, 1]
    apart = np.abs(loop[:, 1] - y_main)
    overlapping = loop[(apart > 0.3 * half_width) & (apart < 0.9 * half_width)][0]
    parted = loop[apart > 4 * half_width][0]
    assert names[index.nearest(*overlapping)[0]] == "main"
    assert names[index.nearest(*parted)[0]] == "loop_right"


def test_far_points_fall_back_to_the_full_search() -> None:
    track = make_track("base")
    grid = SegmentGrid(track, reach_m=0.05)
    x0, y0, x1, y1 = track.bounds_m()
    for x, y in [(x0 - 1.0, y0 - 1.0), (-0.8, 0.9), (x1 + 0.3, 0.9)]:  # outside the grid, lost in the middle
        assert grid.nearest(x, y) == pytest.approx(track.nearest((x, y)))


def test_unknown_line_is_rejected() -> None:
    with pytest.raises(ValueError, match="no lines"):
        SegmentGrid(make_track("base"), lines=("loop_left",))
