import math

import numpy as np
import pytest

from robot import CarSpec, Simulator, make_track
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
