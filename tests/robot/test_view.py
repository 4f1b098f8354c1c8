"""FloorView reads a floor as the simulator does, and mark_facts says what the camera saw of the marks."""

import dataclasses

import numpy as np
import pytest

from robot import Simulator, make_track
from robot.marks import Mark
from robot.track import rasterize, rasterize_mark_ids
from robot.view import FloorView, mark_facts

# The base track's bottom straight runs east along y = 0.5 from x = -2.3 (arc length 0 of its main line).
Y_LINE, X_START = 0.5, -2.3


def _marked_base(*marks: Mark):
    return dataclasses.replace(make_track("base"), marks=marks)


def test_view_reads_what_the_simulator_observes_at_the_same_pose():
    track = _marked_base(Mark("cue", 0, 1, "main", 1.3), Mark("probe", 0, 1, "main", 1.5))
    view = FloorView(track)
    sim = Simulator(track)
    x0, y0, x1, y1 = track.bounds_m()
    rng = np.random.default_rng(0)
    try:
        # Poses on the line, beside the marks, and out at the floor's edge (the clamped path).
        poses = [(-1.18, 0.5, 0.0), (-0.96, 0.51, 0.03), (x0 + 0.01, y0 + 0.01, 2.0), (x1 + 0.5, 0.5, 1.0)]
        poses += [(rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)) for _ in range(30)]
        seen = 0
        for pose in poses:
            sim.reset(pose)
            obs = sim.observe()
            np.testing.assert_array_equal(view.camera(obs.pose), obs.image)
            np.testing.assert_array_equal(view.line_sensors(obs.pose), obs.line_sensors)
            seen += int((view.mark_image(obs.pose) >= 0).any())
        assert seen >= 2  # the comparison covered frames with marks in them
        np.testing.assert_array_equal(view.camera_frames(np.array([o for o in poses])),
                                      np.stack([view.camera(p) for p in poses]))
    finally:
        sim.close()


def test_mark_ids_are_exactly_the_painted_mark_cells():
    marks = (Mark("cue", 0, 1, "main", 1.3), Mark("probe", 0, 1, "main", 1.5), Mark("cue", 1, -1, "main", 2.0))
    track = _marked_base(*marks)
    painted, bare = rasterize(track), rasterize(make_track("base"))
    ids = rasterize_mark_ids(track)
    assert ids.shape == painted.cells.shape and ids.dtype == np.int16
    # Marks are painted line-coloured and nowhere but where the id raster has them.
    np.testing.assert_array_equal(painted.cells ^ bare.cells, ids >= 0)
    iy, ix = np.nonzero(ids >= 0)
    x = painted.origin_m[0] + (ix + 0.5) * painted.res_m
    y = painted.origin_m[1] + (iy + 0.5) * painted.res_m
    for k, m in enumerate(marks):
        mine = ids[iy, ix] == k
        # 3 cm x 2.5 cm at 2 mm cells: 15 x 12.5 cells, so 13-16 x 12-14.
        assert 12 * 12 <= mine.sum() <= 16 * 14, (k, mine.sum())
        assert x[mine].min() == pytest.approx(X_START + m.s_m, abs=0.002)
        assert x[mine].max() == pytest.approx(X_START + m.s_m + m.length_m, abs=0.002)
        offset = (y[mine] - Y_LINE) * m.side  # toward the mark's side: left of east is north
        assert offset.min() == pytest.approx(m.inner_m, abs=0.002) and offset.max() == pytest.approx(m.outer_m, abs=0.002)


def _straight_drive(x_from: float, x_to: float, step_m: float) -> np.ndarray:
    xs = np.arange(x_from, x_to, step_m)
    return np.stack([xs, np.full_like(xs, Y_LINE), np.zeros_like(xs)], axis=1)  # (T, 3)


def test_mark_facts_first_appearance_and_pixels_on_a_straight():
    cue = Mark("cue", 0, 1, "main", 1.3, delay_steps=40)  # x in [-1.0, -0.97], 3.5-6 cm left (north)
    probe = Mark("probe", 0, 1, "main", 1.5, delay_steps=40)  # x in [-0.8, -0.77]
    track = _marked_base(cue, probe)
    poses = _straight_drive(-1.4, -0.8, 0.001)
    facts = mark_facts(FloorView(track), poses)
    x = poses[:, 0]
    # Row 0's pixel centres lie 19.5 cm ahead of the axle, row 7's 12.5 cm: a mark is in view from the
    # pose where row 0 reaches its near end until row 7 passes its far end (to a raster cell and a step).
    for k, m in enumerate((cue, probe)):
        near = X_START + m.s_m
        first = facts.first_step[k]
        assert x[first] + 0.195 == pytest.approx(near, abs=0.003), k
        onsets = np.flatnonzero(facts.onset & (facts.mark == k))
        assert onsets.tolist() == [first]
        _, start, last = next(a for a in facts.appearances() if a[0] == k)
        assert start == first and x[last] + 0.125 == pytest.approx(near + m.length_m, abs=0.003)
        # At its first frame only the far row sees it, in the left columns (the mark is 3.5-6 cm left).
        rows, cols = np.nonzero(facts.images[first] == k)
        assert set(rows.tolist()) == {0} and {0, 1} <= set(cols.tolist()) <= {0, 1, 2}
        assert (facts.images[first - 1] != k).all()
        assert facts.role[first] == k and facts.pair[first] == 0 and facts.delay_steps[first] == 40
        assert facts.side[first] == 1
    # Fully in view the mark covers 3 rows x 2-3 columns; the frame's mark is the newest one in view.
    middle = int(np.argmin(np.abs(x + 0.16 - (X_START + cue.s_m + cue.length_m / 2))))  # the footprint's middle
    assert 6 <= facts.pixels[middle, 0] <= 9
    np.testing.assert_array_equal(facts.mask[middle], facts.images[middle] == 0)
    both = np.flatnonzero((facts.pixels > 0).all(axis=1))
    assert len(both) == 0  # 20 cm apart: never in view together here
    none = facts.pixels.sum(axis=1) == 0
    assert (facts.mark[none] == -1).all() and (facts.role[none] == -1).all() and not facts.onset[none].any()


def test_the_newer_of_two_marks_in_view_is_the_frames_mark():
    cue = Mark("cue", 0, -1, "main", 1.3, delay_steps=10)
    probe = Mark("probe", 0, -1, "main", 1.35, delay_steps=10)  # 5 cm on: both in view for a while
    facts = mark_facts(FloorView(_marked_base(cue, probe)), _straight_drive(-1.3, -1.0, 0.002))
    both = np.flatnonzero((facts.pixels > 0).all(axis=1))
    assert len(both) > 5
    assert (facts.mark[both] == 1).all()  # the probe appeared last
    assert facts.onset[facts.first_step[1]] and facts.mark[facts.first_step[1]] == 1
    np.testing.assert_array_equal(facts.mask[both], facts.images[both] == 1)
    assert ((facts.images[both] == 0).any(axis=(1, 2))).all()  # the cue's pixels stay in `images`
