"""The cue-delay task: its layout rules, sides and twins, marks in track files, and drives on it."""

import dataclasses
import json

import numpy as np
import pytest

from robot import (SEEDED_TRACK_NAMES, TRACK_NAMES, LineFollower, SimConfig, Simulator, TrackError,
                   controller_config, load_track_json, make_track, rasterize, resolve_track)
from robot.cue import (CUE_OU_TURN_STD_RAD_S, CueDelayConfig, check_layout, cue_controller_config, cue_sides,
                       draw_sides, pair_delays, pair_ids, twin, with_sides)
from robot.marks import Mark, point_at
from robot.track import rasterize_mark_ids
from robot.view import FloorView, mark_facts

CFG = CueDelayConfig()


def _drive(track, steps: int, controller, seed: int = 0):
    """(commands (T, 2), poses (T, 3), frames (T, 8, 12), line sensors (T, 3)) of a drive of the simulator."""
    sim = Simulator(track)
    ctl = LineFollower(controller, seed=seed)
    commands, poses, frames, sensors = [], [], [], []
    try:
        obs = sim.observe()
        for _ in range(steps):
            cmd = ctl.act(obs.image, obs.line_sensors)
            commands.append(cmd)
            poses.append(obs.pose)
            frames.append(obs.image)
            sensors.append(obs.line_sensors)
            sim.step(cmd)
            obs = sim.observe()
    finally:
        sim.close()
    return np.array(commands), np.array(poses), np.array(frames), np.array(sensors)


def _lap_steps(track) -> int:
    return int(track.drawn["lap_m"] / CFG.step_m) + 60


@pytest.fixture(scope="module")
def twins():
    """A cue-delay track with drawn sides and its twin, each driven one lap with the exploring controller."""
    drawn, other = draw_sides(make_track("cue_delay", 4), np.random.default_rng(11))
    steps = _lap_steps(drawn)
    return drawn, other, _drive(drawn, steps, cue_controller_config(True), seed=5), \
        _drive(other, steps, cue_controller_config(True), seed=5)


@pytest.fixture(scope="module")
def quiet():
    """A cue-delay track driven one lap without exploration noise."""
    track = make_track("cue_delay", 9)
    return track, _drive(track, _lap_steps(track), cue_controller_config(False))


# --- the track kind ---------------------------------------------------------------------------------------
def test_cue_delay_is_a_builtin_track_drawn_from_its_seed():
    assert "cue_delay" in TRACK_NAMES and "cue_delay" in SEEDED_TRACK_NAMES
    a, b, c = make_track("cue_delay", 3), resolve_track("cue_delay", seed=3), make_track("cue_delay", 4)
    assert a.marks == b.marks and np.array_equal(a.lines[0].points_m, b.lines[0].points_m)
    assert a.marks != c.marks
    assert len(a.marks) == 2 * len(CFG.delays_steps) * CFG.pairs_per_delay
    other = make_track("cue_delay", 3, cue=CueDelayConfig(delays_steps=(5, 40), pairs_per_delay=3))
    assert sorted(m.delay_steps for m in other.marks if m.role == "cue") == [5, 5, 5, 40, 40, 40]


def _straight_around(track, s_lo: float, s_hi: float) -> bool:
    """Whether the main line's tangent is the same everywhere from s_lo to s_hi (sampled every 5 mm)."""
    line = track.line(track.main_line)
    tangents = np.array([point_at(line.vertices_m, s, True)[1] for s in np.arange(s_lo, s_hi, 0.005)])
    return bool(np.abs(tangents - tangents[0]).max() < 1e-9)


@pytest.mark.parametrize("seed,config", [(s, CFG) for s in (0, 1, 2, 5, 8, 13, 21, 34)]
                         + [(7, CueDelayConfig(delays_steps=(5, 40, 150), pairs_per_delay=1)),
                            (2, CueDelayConfig(pairs_per_delay=3, loop_radius_m=(1.8, 2.4)))])
def test_layout_rules_hold_over_seeds(seed, config):
    track = make_track("cue_delay", seed, cue=config)
    assert check_layout(track, config) == []
    # The same rules, measured here another way.
    sensors, cam = SimConfig().line_sensors, SimConfig().camera
    marks = sorted(track.marks, key=lambda m: m.s_m)
    lap = track.line("main").length_m
    for m in marks:
        assert m.inner_m >= sensors.spacing_m + config.tracking_envelope_m  # beyond the sensors' reach
        assert m.outer_m <= cam.cols * 0.01 / 2  # inside the camera's half-width
        # The line straight from settle_m before the camera (20 cm ahead) sees the mark to approach_m past
        # the sensors (7 cm ahead) leaving it.
        assert _straight_around(track, m.s_m - 0.2 - config.settle_m, m.s_m + m.length_m - 0.07 + config.approach_m)
    for cue, probe in zip(marks[0::2], marks[1::2]):  # along the line: cue, its probe, the next cue, ...
        assert (cue.role, probe.role, cue.pair) == ("cue", "probe", probe.pair)
        assert cue.side == probe.side and cue.delay_steps == probe.delay_steps
        assert probe.s_m - cue.s_m == pytest.approx(cue.delay_steps * config.step_m, abs=1e-9)
    for probe, cue in zip(marks[1::2], marks[2::2] + [dataclasses.replace(marks[0], s_m=marks[0].s_m + lap)]):
        # The next cue enters the view (20 cm ahead) after the probe has left it (12 cm ahead) + the gap.
        assert cue.s_m - 0.20 >= probe.s_m + probe.length_m - 0.12 + config.pair_gap_m - 1e-9


def _moved(track, k: int, **change):
    marks = list(track.marks)
    marks[k] = dataclasses.replace(marks[k], **change)
    return dataclasses.replace(track, marks=tuple(marks))


def test_check_layout_names_each_broken_rule():
    track = make_track("cue_delay", 1)
    marks = sorted(range(len(track.marks)), key=lambda k: track.marks[k].s_m)
    first_cue, first_probe, second_cue = marks[0], marks[1], marks[2]
    cases = {
        "line sensors' reach": _moved(track, first_cue, inner_m=0.025),
        "half-width": _moved(track, first_cue, outer_m=0.07),
        "outer pixel column": _moved(track, first_cue, inner_m=0.045, outer_m=0.06),
        "not straight": _moved(track, first_cue, s_m=0.05),
        "not delay": _moved(track, first_probe, s_m=track.marks[first_probe].s_m + 0.02),
        "its cue on": _moved(track, first_probe, side=-track.marks[first_probe].side),
        "interleave": _moved(track, second_cue, s_m=track.marks[first_probe].s_m + 0.06),
        "one cue and one probe": _moved(track, first_probe, role="cue"),
    }
    for words, broken in cases.items():
        problems = check_layout(broken)
        assert any(words in p for p in problems), (words, problems)
    assert check_layout(track) == []


def test_config_is_validated_field_by_field():
    for field, value in (("delays_steps", (10, 10)), ("delays_steps", ()), ("pairs_per_delay", 0),
                         ("mark_inner_m", 0.01), ("mark_outer_m", 0.03), ("step_m", 0.0), ("corners", (2, 4)),
                         ("loop_radius_m", (2.0, 1.0)), ("settle_m", -0.1)):
        with pytest.raises(ValueError, match=f"CueDelayConfig.{field}"):
            CueDelayConfig(**{field: value})


def test_pairs_that_cannot_fit_are_a_track_error():
    with pytest.raises(TrackError, match="pairs do not fit"):
        make_track("cue_delay", 0, cue=CueDelayConfig(pairs_per_delay=20, loop_radius_m=(1.3, 1.4)))


# --- sides and twins --------------------------------------------------------------------------------------
def test_drawn_sides_put_each_probe_on_its_cues_side_and_the_twin_flips_all():
    track = make_track("cue_delay", 2)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(5):
        drawn, other = draw_sides(track, rng)
        for t in (drawn, other):
            side = {m.pair: m.side for m in t.marks if m.role == "cue"}
            assert all(m.side == side[m.pair] for m in t.marks)
        for a, b, base in zip(drawn.marks, other.marks, track.marks):
            assert b.side == -a.side
            assert dataclasses.replace(a, side=base.side) == base == dataclasses.replace(b, side=base.side)
        seen |= set(cue_sides(drawn))
        assert twin(other).marks == drawn.marks
    assert seen == {1, -1}
    sides = [1, -1] * (len(pair_ids(track)) // 2)
    assert cue_sides(with_sides(track, sides)) == tuple(sides)
    with pytest.raises(ValueError, match="one side"):
        with_sides(track, [1])


def test_cue_controller_lowers_only_the_yaw_rate_exploration():
    assert cue_controller_config(False) == controller_config(False)
    explore = cue_controller_config(True)
    assert explore.ou_turn_std_rad_s == CUE_OU_TURN_STD_RAD_S < controller_config(True).ou_turn_std_rad_s
    assert dataclasses.replace(explore, ou_turn_std_rad_s=0.35) == controller_config(True)


# --- marks in track files ---------------------------------------------------------------------------------
def test_marks_round_trip_through_json(tmp_path):
    track = draw_sides(make_track("cue_delay", 6), np.random.default_rng(1))[0]
    path = tmp_path / "cue.json"
    path.write_text(json.dumps(track.to_dict()))
    back = load_track_json(path)
    assert back.marks == track.marks and back.drawn == track.drawn
    np.testing.assert_array_equal(rasterize(back).cells, rasterize(track).cells)
    np.testing.assert_array_equal(rasterize_mark_ids(back), rasterize_mark_ids(track))
    # A track without marks writes no "marks" key, and a file without one loads with none.
    base = make_track("base").to_dict()
    assert "marks" not in base
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps(base))
    assert load_track_json(plain).marks == ()


def test_bad_marks_in_a_file_are_one_line_track_errors(tmp_path):
    good = make_track("base").to_dict()
    mark = {"role": "cue", "pair": 0, "side": 1, "line": "main", "s_m": 1.0}
    for change, words in (({"side": 0}, "Mark.side"), ({"role": "hint"}, "Mark.role"), ({"line": "nope"}, "not one of"),
                          ({"inner_m": 0.01}, "touches its line"), ({"s_m": 99.0}, "not below the length")):
        path = tmp_path / "bad.json"
        path.write_text(json.dumps({**good, "marks": [{**mark, **change}]}))
        with pytest.raises(TrackError, match=words) as err:
            load_track_json(path)
        assert "\n" not in str(err.value)
    overlapping = dataclasses.replace(make_track("base"), marks=(Mark("cue", 0, 1, "main", 1.0),
                                                                 Mark("probe", 0, 1, "main", 1.02)))
    with pytest.raises(TrackError, match="overlap"):
        rasterize_mark_ids(overlapping)
    # A mark beside one line that lies on another (the junction track's passing loop, 22 cm aside).
    junction = make_track("junction")
    across = dataclasses.replace(junction, marks=(Mark("cue", 0, -1, "main", 1.2, inner_m=0.2, outer_m=0.24),))
    with pytest.raises(TrackError, match="covers a line"):
        rasterize(across)


# --- drives ----------------------------------------------------------------------------------------------
def test_twin_drives_have_the_same_actions_and_frames_that_differ_only_at_marks(twins):
    drawn, other, (cmd_a, pose_a, frames_a, sensors_a), (cmd_b, pose_b, frames_b, sensors_b) = twins
    # The controller does not react to the marks: commands and poses equal to the bit.
    assert np.array_equal(cmd_a, cmd_b) and np.array_equal(pose_a, pose_b)
    np.testing.assert_array_equal(sensors_a, sensors_b)
    view_a, view_b = FloorView(drawn), FloorView(other)
    # The twin frame is the drive's pose read through the twin's floor.
    np.testing.assert_array_equal(view_a.camera_frames(pose_a), frames_a)
    np.testing.assert_array_equal(view_b.camera_frames(pose_a), frames_b)
    marks_a, marks_b = view_a.mark_images(pose_a), view_b.mark_images(pose_a)
    differ = frames_a != frames_b
    assert not (differ & (marks_a < 0) & (marks_b < 0)).any()
    # ... and they do differ there: every mark was seen, on the side it lies on in each twin.
    assert differ.sum() > 20 * len(drawn.marks)
    assert set(np.unique(marks_a[marks_a >= 0])) == set(range(len(drawn.marks)))
    np.testing.assert_array_equal(differ, (marks_a >= 0) ^ (marks_b >= 0))
    # No line sensor is ever over a mark in either twin.
    assert (view_a.sensor_mark_readings(pose_a) < 0).all() and (view_b.sensor_mark_readings(pose_a) < 0).all()


def test_first_appearance_in_the_simulators_frames_is_where_the_facts_say(quiet):
    track, (_, poses, frames, _) = quiet
    facts = mark_facts(FloorView(track), poses)
    bare = FloorView(dataclasses.replace(track, marks=())).camera_frames(poses)  # (T, 8, 12) the line alone
    painted = frames != bare  # what the marks added to each frame the simulator showed
    for k in range(len(track.marks)):
        first = int(facts.first_step[k])
        assert first > 0, k
        assert painted[first][facts.images[first] == k].all() and (facts.images[first] == k).any()
        assert not (facts.images[first - 1] == k).any()
        np.testing.assert_array_equal(painted[first - 1], facts.images[first - 1] >= 0)
        np.testing.assert_array_equal(painted[first], facts.images[first] >= 0)
        assert facts.onset[first] and facts.mark[first] == k


def test_first_appearance_is_where_the_car_reaches_the_mark(twins):
    drawn, _, (_, poses, _, _), _ = twins
    facts = mark_facts(FloorView(drawn), poses)
    s_car = np.array([drawn.nearest(p[:2])[1] for p in poses])  # (T,) arc length of the axle
    for k, m in enumerate(drawn.marks):
        # Row 0's pixel centres lie 19.5 cm ahead of the axle.
        reached = int(np.argmax(s_car + 0.195 >= m.s_m))
        assert abs(int(facts.first_step[k]) - reached) <= 2, (k, facts.first_step[k], reached)


def test_measured_delays_are_nominal_without_exploration(quiet):
    track, (_, poses, _, _) = quiet
    delays = pair_delays(track, mark_facts(FloorView(track), poses).first_step)
    assert len(delays) == len(CFG.delays_steps) * CFG.pairs_per_delay
    for nominal, measured in delays.values():
        assert abs(measured - nominal) <= 1, delays  # measured: equal, or one step short (4 seeds)
