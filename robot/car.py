"""The differential-drive line-tracer car: its dimensions, its URDF, and wheel control.

Car frame: origin at the midpoint of the wheel axle at axle height, x forward, y left, z up. The two
driven wheels sit on revolute joints about +y (a positive wheel velocity drives the car forward); a
frictionless ball caster under the front keeps it level.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

LEFT_WHEEL_JOINT = "left_wheel_joint"
RIGHT_WHEEL_JOINT = "right_wheel_joint"
CASTER_JOINT = "caster_joint"
SHIPPED_URDF = "line_tracer.urdf"


@dataclass(frozen=True)
class CarSpec:
    """Dimensions (m), masses (kg) and wheel drive limits of the car; defaults make a 16 cm line tracer."""

    chassis_length_m: float = 0.16
    chassis_width_m: float = 0.10
    chassis_height_m: float = 0.025
    # The axle sits 3 cm behind the chassis centre so that the caster carries a little of the weight.
    chassis_offset_x_m: float = 0.03
    chassis_mass_kg: float = 0.40
    wheel_radius_m: float = 0.03
    wheel_width_m: float = 0.015
    wheel_mass_kg: float = 0.05
    wheel_separation_m: float = 0.12
    caster_radius_m: float = 0.012
    caster_x_m: float = 0.09
    caster_mass_kg: float = 0.01
    wheel_friction: float = 1.0
    # Enough to accelerate the 0.5 kg car at ~3 m/s^2 while keeping the wheels from spinning.
    max_wheel_torque_nm: float = 0.05
    max_wheel_vel_rad_s: float = 15.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"CarSpec.{name} must be a positive finite number, got {value!r}")
        if self.wheel_separation_m <= self.wheel_width_m:
            raise ValueError(f"CarSpec.wheel_separation_m must exceed wheel_width_m, got {self.wheel_separation_m}")
        if self.caster_radius_m >= self.wheel_radius_m:
            raise ValueError(f"CarSpec.caster_radius_m must be below wheel_radius_m, got {self.caster_radius_m}")

    def body_velocity(self, wheel_vel_rad_s: np.ndarray) -> tuple[float, float]:
        """(forward speed m/s, yaw rate rad/s) that wheel velocities (left, right) give without slip."""
        left, right = float(wheel_vel_rad_s[0]), float(wheel_vel_rad_s[1])
        v = self.wheel_radius_m * (left + right) / 2
        omega = self.wheel_radius_m * (right - left) / self.wheel_separation_m
        return v, omega

    def wheel_velocity(self, speed_m_s: float, yaw_rate_rad_s: float) -> np.ndarray:
        """Wheel velocities (left, right) in rad/s for a body speed and yaw rate (inverse kinematics)."""
        half = yaw_rate_rad_s * self.wheel_separation_m / 2
        return np.array([(speed_m_s - half) / self.wheel_radius_m, (speed_m_s + half) / self.wheel_radius_m])


def _box_inertia(m: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    return m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12


def _inertial(mass: float, ixx: float, iyy: float, izz: float, origin: str = "0 0 0") -> str:
    return (
        f'<inertial><origin xyz="{origin}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )


def car_urdf(spec: CarSpec) -> str:
    """The URDF text of a car with `spec`'s dimensions (the shipped asset is this for the defaults)."""
    s = spec
    chassis_z = s.chassis_height_m / 2 - 0.005
    r, w = s.wheel_radius_m, s.wheel_width_m
    wheel_i = (s.wheel_mass_kg * (3 * r * r + w * w) / 12, s.wheel_mass_kg * r * r / 2)
    caster_i = 2 * s.caster_mass_kg * s.caster_radius_m**2 / 5
    caster_z = s.caster_radius_m - r
    chassis_i = _box_inertia(s.chassis_mass_kg, s.chassis_length_m, s.chassis_width_m, s.chassis_height_m)
    # The centre of mass sits at the box centre, ahead of the axle: the caster carries that share of
    # the weight and the motors' reaction torque cannot tip the car onto its tail.
    chassis_origin = f"{s.chassis_offset_x_m:.6g} 0 {chassis_z:.6g}"
    chassis = (
        f'<origin xyz="{s.chassis_offset_x_m:.6g} 0 {chassis_z:.6g}"/>'
        f'<geometry><box size="{s.chassis_length_m:.6g} {s.chassis_width_m:.6g} {s.chassis_height_m:.6g}"/></geometry>'
    )

    def wheel(side: str, y: float) -> str:
        geom = (
            f'<origin xyz="0 0 0" rpy="{math.pi / 2:.9f} 0 0"/>'
            f'<geometry><cylinder radius="{r:.6g}" length="{w:.6g}"/></geometry>'
        )
        return (
            f'  <link name="{side}_wheel">\n'
            f'    <visual>{geom}<material name="tyre"/></visual>\n'
            f"    <collision>{geom}</collision>\n"
            f"    {_inertial(s.wheel_mass_kg, wheel_i[0], wheel_i[1], wheel_i[0])}\n"
            f"  </link>\n"
            f'  <joint name="{side}_wheel_joint" type="continuous">\n'
            f'    <parent link="chassis"/><child link="{side}_wheel"/>\n'
            f'    <origin xyz="0 {y:.6g} 0"/><axis xyz="0 1 0"/>\n'
            f"  </joint>\n"
        )

    caster_geom = f'<origin xyz="0 0 0"/><geometry><sphere radius="{s.caster_radius_m:.6g}"/></geometry>'
    return (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by robot.car.car_urdf(CarSpec()); edit CarSpec, not this file. -->\n"
        '<robot name="line_tracer">\n'
        '  <material name="body"><color rgba="0.1 0.35 0.8 1"/></material>\n'
        '  <material name="tyre"><color rgba="0.15 0.15 0.15 1"/></material>\n'
        '  <material name="steel"><color rgba="0.7 0.7 0.7 1"/></material>\n'
        '  <link name="chassis">\n'
        f'    <visual>{chassis}<material name="body"/></visual>\n'
        f"    <collision>{chassis}</collision>\n"
        f"    {_inertial(s.chassis_mass_kg, *chassis_i, origin=chassis_origin)}\n"
        "  </link>\n"
        + wheel("left", s.wheel_separation_m / 2)
        + wheel("right", -s.wheel_separation_m / 2)
        + '  <link name="caster">\n'
        f'    <visual>{caster_geom}<material name="steel"/></visual>\n'
        f"    <collision>{caster_geom}</collision>\n"
        f"    {_inertial(s.caster_mass_kg, caster_i, caster_i, caster_i)}\n"
        "  </link>\n"
        f'  <joint name="{CASTER_JOINT}" type="fixed">\n'
        '    <parent link="chassis"/><child link="caster"/>\n'
        f'    <origin xyz="{s.caster_x_m:.6g} 0 {caster_z:.6g}"/>\n'
        "  </joint>\n"
        "</robot>\n"
    )


def shipped_urdf_path() -> Path:
    """Path of the URDF shipped in `assets/` (the car with default `CarSpec`)."""
    return Path(str(resources.files("assets").joinpath(SHIPPED_URDF)))
