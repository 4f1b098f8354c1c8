import json
import math

import numpy as np
import pytest

from robot import FamilyConfig, LineFollower, Simulator, Track, TrackError, make_track, procedural_track, rasterize
from envs import ControllerPolicy, LineTracerEnv
from envs.episode import run_episode
from robot.family import CLEARANCE_M, turn_radii_m
from robot.track import Line

# A small figure-eight: about 12 m, a lap in ~2400 steps.
FIGURE_EIGHT = dict(crossing_probability=1.0, forks=(0, 0), wiggle_probability=0.0, dash_probability=0.0,
                    loop_radius_m=(1.0, 1.0), width_m=(0.025, 0.025))


def test_draws_respect_ranges_over_seeds():
    cfg = FamilyConfig()
    for seed in range(12):
        d = procedural_track(seed, cfg).drawn
        assert d["seed"] == seed
        assert cfg.width_m[0] <= d["width_m"] <= cfg.width_m[1]
        assert cfg.min_radius_m[0] <= d["min_radius_m"] <= cfg.min_radius_m[1]
        assert cfg.forks[0] <= d["forks"] <= cfg.forks[1]
        if d["dash_m"] is not None:
            assert cfg.dash_on_m[0] <= d["dash_m"][0] <= cfg.dash_on_m[1]
            assert cfg.dash_off_m[0] <= d["dash_m"][1] <= cfg.dash_off_m[1]
        if d["wiggle_amplitude_m"] is not None:
            assert cfg.wiggle_amplitude_m[0] <= d["wiggle_amplitude_m"] <= cfg.wiggle_amplitude_m[1]
        if d["crossing_angle_deg"] is not None:
            assert cfg.crossing_angle_deg[0] <= d["crossing_angle_deg"] <= cfg.crossing_angle_deg[1]


def test_fixed_values_and_features_on_off():
    cfg = FamilyConfig(width_m=(0.02, 0.02), dash_probability=0.0, wiggle_probability=0.0, forks=(1, 1),
                       crossing_probability=0.0, min_radius_m=(0.35, 0.35))
    for seed in range(4):
        track = procedural_track(seed, cfg)
        assert all(line.width_m == 0.02 and line.dash_m is None for line in track.lines)
        assert len(track.lines) == 2 and {j.kind for j in track.junctions} == {"fork", "merge"}
        main = track.line("main")
        # The tightest turn is the drawn radius (to the sampling), not wider.
        assert turn_radii_m(main.vertices_m[:-1]).min() == pytest.approx(0.35, rel=0.02)
    on = FamilyConfig(dash_probability=1.0, dash_on_m=(0.05, 0.05), dash_off_m=(0.02, 0.02), crossing_probability=1.0,
                      forks=(0, 0))
    track = procedural_track(3, on)
    assert track.lines[0].dash_m == (0.05, 0.02)
    assert [j.kind for j in track.junctions] == ["cross"] and track.drawn["crossings"] == 1


def test_same_seed_same_track_and_json_round_trip():
    a, b, c = procedural_track(5), procedural_track(5), procedural_track(6)
    np.testing.assert_array_equal(a.lines[0].points_m, b.lines[0].points_m)
    assert a.drawn == b.drawn and a.drawn != c.drawn
    again = Track.from_dict(json.loads(json.dumps(a.to_dict())))
    assert again.drawn == a.drawn and again.name == "procedural"
    assert make_track("procedural", 5).drawn == a.drawn


def test_lines_keep_apart_and_fit_the_floor():
    for seed in range(8):
        track = procedural_track(seed)
        x0, y0, x1, y1 = track.bounds_m(margin_m=0)
        assert max(x1 - x0, y1 - y0) < 10.0
        main = track.line("main").points_m
        s = np.arange(len(main)) * 0.01
        d = np.linalg.norm(main[:, None] - main[None], axis=2)
        gap = np.abs(s[:, None] - s[None])
        gap = np.minimum(gap, s[-1] - gap)
        close = (d < CLEARANCE_M) & (gap > 0.5)
        for j in track.junctions:  # only where a point is inside the crossing's zone
            if j.kind == "cross":
                near = np.linalg.norm(main - j.center_m, axis=1) <= j.radius_m
                close &= ~(near[:, None] | near[None])
        assert not close.any(), seed


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="width_m"):
        FamilyConfig(width_m=(0.03, 0.02))
    with pytest.raises(ValueError, match="crossing_probability"):
        FamilyConfig(crossing_probability=1.5)
    with pytest.raises(ValueError, match="forks"):
        FamilyConfig(forks=(0, 9))
    with pytest.raises(ValueError, match="concave_probability"):
        FamilyConfig(concave_probability=-0.1)
    with pytest.raises(ValueError, match="wiggle_amplitude_m"):
        FamilyConfig(wiggle_amplitude_m=(0.2, 0.2), wiggle_wavelength_m=(0.3, 0.3), min_radius_m=(0.5, 0.5))


def _drive(track, steps, seed):
    """Drive; returns the headings entering and leaving each crossing zone and the longest line loss."""
    sim, ctl = Simulator(track), LineFollower(seed=seed)
    cross = [j for j in track.junctions if j.kind == "cross"]
    passes, inside, lost, worst = [], None, 0, 0
    try:
        for _ in range(steps):
            o = sim.observe()
            sim.step(ctl.act(o.image, o.line_sensors))
            x, y, yaw = o.pose.tolist()
            for j in cross:
                r = math.hypot(x - j.center_m[0], y - j.center_m[1])
                if inside is None and r < j.radius_m:
                    inside = yaw
                elif inside is not None and r > j.radius_m + 0.2:
                    passes.append(abs((yaw - inside + math.pi) % (2 * math.pi) - math.pi))
                    inside = None
            lost = lost + 1 if not o.image.any() else 0
            worst = max(worst, lost)
    finally:
        sim.close()
    return passes, worst


@pytest.mark.parametrize("angle", [40.0, 65.0, 90.0])
def test_controller_goes_straight_through_crossings(angle):
    cfg = FamilyConfig(**{**FIGURE_EIGHT, "crossing_angle_deg": (angle, angle)})
    for seed in range(3):
        passes, worst = _drive(procedural_track(seed, cfg), 3000, seed)
        assert len(passes) >= 2, "reached the crossing less than twice"
        assert max(passes) < math.radians(20), (seed, passes)  # no turn onto the other strand
        assert worst <= 10


def test_controller_follows_the_tightest_turns():
    cfg = FamilyConfig(min_radius_m=(0.3, 0.3), crossing_probability=0.0, forks=(0, 0), width_m=(0.012, 0.012))
    for seed in range(2):
        _, worst = _drive(procedural_track(seed, cfg), 1200, seed)
        assert worst <= 10


CONCAVE = dict(concave_probability=1.0, crossing_probability=0.0)


def _turning_deg(points_m: np.ndarray) -> tuple[float, float]:
    """Total left and right turning (degrees) around a closed line's points."""
    step = np.roll(points_m, -1, axis=0) - points_m  # (K, 2)
    heading = np.arctan2(step[:, 1], step[:, 0])
    turn = (np.roll(heading, -1) - heading + math.pi) % (2 * math.pi) - math.pi  # (K,)
    return math.degrees(turn[turn > 0].sum()), math.degrees(-turn[turn < 0].sum())


def test_concave_loops_turn_both_ways_within_the_rules():
    dents = set()
    for seed in range(8):
        track = procedural_track(seed, FamilyConfig(**CONCAVE))
        d, main = track.drawn, track.line("main").vertices_m[:-1]
        dents.add(d["concave_corners"])
        left, right = _turning_deg(main)
        # Once round (360 degrees net), plus a reflex turn the other way at each dent.
        assert abs(abs(left - right) - 360) < 1 and min(left, right) > 10 * d["concave_corners"] > 0, (seed, left, right)
        assert turn_radii_m(main).min() >= d["min_radius_m"] * (1 - 1e-6)
        s = np.arange(len(main)) * 0.01
        gap = np.abs(s[:, None] - s[None])
        gap = np.minimum(gap, s[-1] - gap)
        close = (np.linalg.norm(main[:, None] - main[None], axis=2) < CLEARANCE_M) & (gap > 0.5)
        assert not close.any(), seed
    assert dents == {1, 2}  # kidneys and peanuts


def test_convex_loops_are_the_tracks_they_were_without_concave_ones():
    # The dents draw from their own stream: a loop left convex is the seed's track with concave loops off.
    kept = 0
    for seed in range(10):
        track, off = procedural_track(seed), procedural_track(seed, FamilyConfig(concave_probability=0.0))
        assert off.drawn["concave_corners"] == 0
        if track.drawn["concave_corners"] == 0:
            kept += 1
            np.testing.assert_array_equal(track.lines[0].points_m, off.lines[0].points_m)
            assert track.start_pose == off.start_pose and len(track.lines) == len(off.lines)
    assert 0 < kept < 10


def test_controller_follows_concave_loops():
    # Seed 6 is a peanut (two dents), 7 a kidney with a passing loop.
    for seed, dents in ((6, 2), (7, 1)):
        track = procedural_track(seed, FamilyConfig(**CONCAVE))
        assert track.drawn["concave_corners"] == dents
        env = LineTracerEnv(track="procedural", track_seed=seed, family=FamilyConfig(**CONCAVE),
                            lost_line_timeout_s=math.inf)
        try:
            episode = run_episode(env, ControllerPolicy(env, seed=seed), 2500, seed=seed)
        finally:
            env.close()
        assert episode.laps >= 1 and episode.line_losses == 0, (seed, episode)


def test_too_large_track_is_a_one_line_error():
    huge = Track("huge", (Line("main", np.array([[0.0, 0.0], [1e9, 0.0]])),), start_pose=(0, 0, 0))
    with pytest.raises(TrackError, match="limit") as err:
        rasterize(huge)
    assert "\n" not in str(err.value)
    wide = Track("wide", (Line("main", np.array([[0.0, 0.0], [100.0, 100.0]])),), start_pose=(0, 0, 0))
    with pytest.raises(TrackError, match="cells"):
        rasterize(wide)
