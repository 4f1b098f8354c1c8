import numpy as np
import pytest

from robot import TRACK_NAMES, ControllerConfig, LineFollower, Simulator, make_track


def drive_lap(track_name: str, seed: int, max_steps: int = 4000, config: ControllerConfig | None = None):
    """Drive with the controller until one lap of the main line is done; returns what happened."""
    track = make_track(track_name, seed=seed)
    main = track.line(track.main_line)
    sim = Simulator(track)
    ctl = LineFollower(config, seed=seed)
    progress, last_s, lost, worst_lost, branches = 0.0, None, 0, 0, set()
    steps_on = {name: 0 for name in track.line_names()}
    try:
        for step in range(max_steps):
            obs = sim.observe()
            sim.step(ctl.act(obs.image, obs.line_sensors))
            where = track.locate(obs.pose[:2])
            if ctl.state.at_fork:
                branches.add((ctl.state.branch, where.line))
            branches.add(("line", where.line))
            steps_on[where.line] += 1
            if where.line == track.main_line:
                if last_s is not None:
                    ds = (where.s_m - last_s + main.length_m / 2) % main.length_m - main.length_m / 2
                    progress += ds if abs(ds) < 0.05 else 0.0
                last_s = where.s_m
            else:
                last_s = None
            lost = lost + 1 if obs.image.sum() == 0 else 0
            worst_lost = max(worst_lost, lost)
            if progress >= main.length_m:
                return {"steps": step, "worst_lost": worst_lost, "branches": branches, "done": True,
                        "steps_on": steps_on}
    finally:
        sim.close()
    return {"steps": max_steps, "worst_lost": worst_lost, "branches": branches, "done": False, "steps_on": steps_on}


@pytest.mark.parametrize("name", TRACK_NAMES)
def test_controller_completes_a_lap_of_every_builtin_track(name):
    result = drive_lap(name, seed=1)
    assert result["done"], result
    assert result["worst_lost"] <= 10  # never off the line for more than 0.2 s


def test_junction_branches_follow_the_seeded_policy():
    lines_seen = set()
    for seed in range(4):
        result = drive_lap("junction", seed=seed)
        assert result["done"]
        lines_seen |= {line for kind, line in result["branches"] if kind == "line"}
    # Over a few seeds the car takes both passing loops as well as the main line.
    assert {"main", "loop_right", "loop_left"} <= lines_seen


def test_always_left_never_takes_the_right_loop():
    cfg = ControllerConfig(branch_probs=(1.0, 0.0, 0.0))
    result = drive_lap("junction", seed=0, config=cfg)
    assert result["done"]
    # The left loop is 2.5 m long (~500 steps); near the right loop's merge, exploration noise may
    # swerve the car within a line width of it for a few steps, never onto it.
    assert result["steps_on"]["loop_left"] > 300
    assert result["steps_on"]["loop_right"] < 25


def test_exploration_changes_commands_but_not_without_noise():
    image = np.zeros((8, 12), dtype=np.uint8)
    image[:, 5:7] = 1
    sensors = np.array([0, 1, 0], dtype=np.uint8)
    quiet = LineFollower(ControllerConfig().without_noise(), seed=0)
    a = [quiet.act(image, sensors) for _ in range(5)]
    assert all(np.allclose(a[0], x) for x in a)
    assert a[0][0] == pytest.approx(a[0][1])  # centred straight line -> drive straight
    noisy = LineFollower(seed=0)
    b = [noisy.act(image, sensors) for _ in range(5)]
    assert not all(np.allclose(b[0], x) for x in b)
    again = LineFollower(seed=0)
    np.testing.assert_allclose(b, [again.act(image, sensors) for _ in range(5)])


def test_steers_toward_the_line():
    quiet = LineFollower(ControllerConfig().without_noise(), seed=0)
    image = np.zeros((8, 12), dtype=np.uint8)
    image[:, 9:11] = 1  # line on the right of the image
    left, right = quiet.act(image, np.zeros(3, dtype=np.uint8))
    assert left > right  # turn right


def test_controller_config_validation():
    with pytest.raises(ValueError, match="branch_probs"):
        ControllerConfig(branch_probs=(0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="cruise_speed_m_s"):
        ControllerConfig(cruise_speed_m_s=0)
