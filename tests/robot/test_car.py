import math

import numpy as np
import pytest

from robot import CarSpec, ControllerConfig, LineFollower, Simulator, make_track
from robot.car import car_urdf, shipped_urdf_path


@pytest.fixture(scope="module")
def sim():
    s = Simulator(make_track("base"))
    yield s
    s.close()


def test_shipped_urdf_matches_default_spec():
    assert shipped_urdf_path().read_text() == car_urdf(CarSpec())


def test_car_spec_rejects_bad_values():
    with pytest.raises(ValueError, match="wheel_radius_m"):
        CarSpec(wheel_radius_m=-0.01)
    with pytest.raises(ValueError, match="caster_radius_m"):
        CarSpec(caster_radius_m=0.05)


def test_straight_driving_with_equal_wheel_speeds(sim):
    sim.reset((-1.0, 0.5, 0.0))
    wheel = 8.0
    for _ in range(100):  # 2 s
        sim.step(np.array([wheel, wheel]))
    x, y, yaw = sim.pose()
    expected = wheel * sim.config.car.wheel_radius_m * 2.0
    assert x - (-1.0) == pytest.approx(expected, rel=0.05)
    assert abs(y - 0.5) < 0.01
    assert abs(yaw) < 0.02
    assert sim.wheel_velocity() == pytest.approx([wheel, wheel], abs=0.2)
    assert sim.time_s == pytest.approx(2.0)


@pytest.mark.parametrize("left,right,sign", [(6.0, 9.0, 1), (9.0, 6.0, -1)])
def test_turning_direction_with_unequal_speeds(sim, left, right, sign):
    sim.reset((-1.0, 0.5, 0.0))
    for _ in range(50):
        sim.step(np.array([left, right]))
    x, y, yaw = sim.pose()
    # Right wheel faster turns left (counter-clockwise, yaw grows); the yaw rate follows kinematics.
    _, omega = sim.config.car.body_velocity(np.array([left, right]))
    assert np.sign(yaw) == sign and np.sign(y - 0.5) == sign
    assert yaw == pytest.approx(omega * 1.0, rel=0.15)


def test_commands_are_clipped_to_the_wheel_limit(sim):
    sim.reset()
    applied = sim.step(np.array([100.0, -100.0]))
    limit = sim.config.car.max_wheel_vel_rad_s
    assert applied.tolist() == [limit, -limit]


def test_two_simulators_in_one_process_are_independent():
    a, b = Simulator(make_track("base")), Simulator(make_track("variant1"))
    try:
        assert a.client._client != b.client._client
        for _ in range(50):
            a.step(np.array([8.0, 8.0]))
        x_b = b.pose()[0]
        assert a.pose()[0] > x_b + 0.2  # b did not move when a stepped
    finally:
        a.close()
        b.close()
    assert not a._tmp.exists()


def test_body_kinematics_round_trip():
    spec = CarSpec()
    wheels = spec.wheel_velocity(0.25, 0.8)
    v, w = spec.body_velocity(wheels)
    assert (v, w) == pytest.approx((0.25, 0.8))
    assert math.isclose(wheels.mean() * spec.wheel_radius_m, 0.25)


def _drive(sim: Simulator, steps: int, seed: int) -> np.ndarray:
    """(steps, 5) pose and measured wheel velocities of a line-following drive with exploration noise."""
    follower = LineFollower(ControllerConfig(), sim.config.car, sim.config.camera, seed=seed)
    rows = []
    for _ in range(steps):
        o = sim.observe()
        rows.append(np.concatenate([o.pose, o.wheel_vel_rad_s, [o.time_s]]))
        sim.step(follower.act(o.image, o.line_sensors))
    return np.array(rows)


def test_reset_restores_a_world_equal_to_a_fresh_one():
    # reset() at a pose it has seen restores a saved state instead of rebuilding the world: the next
    # episode must match one in a brand-new simulator bit for bit, whatever ran before it.
    track = make_track("junction")
    expected = []
    for seed in (1, 2):
        with Simulator(track) as fresh:
            expected.append(_drive(fresh, 400, seed))
    with Simulator(track) as reused:
        _drive(reused, 300, 7)  # an earlier, different episode
        for seed, want in zip((1, 2), expected):
            reused.reset()
            assert reused._saved is not None  # the restore path, not a rebuild
            np.testing.assert_array_equal(_drive(reused, 400, seed), want)
        other = (track.start_pose[0] + 0.05, track.start_pose[1], track.start_pose[2])
        reused.reset(other)  # a new pose rebuilds, then restores at that pose
        a = _drive(reused, 200, 3)
        reused.reset(other)
        np.testing.assert_array_equal(_drive(reused, 200, 3), a)


def test_painting_the_floor_forgets_the_saved_state():
    with Simulator(make_track("base")) as sim:
        start = _drive(sim, 100, 1)
        sim.render_topdown(64, 48)  # adds the floor's visual body to the world
        assert sim._saved is None
        sim.reset()
        np.testing.assert_array_equal(_drive(sim, 100, 1), start)
