"""The simulated line-tracer robot: car, tracks with line variants, sensors, controller (PyBullet, numpy)."""

from robot.car import CarSpec
from robot.controller import BRANCHES, ControllerConfig, LineFollower, controller_config
from robot.family import FamilyConfig, procedural_track
from robot.sensors import CameraSpec, LineSensorSpec
from robot.sim import Observation, SimConfig, Simulator
from robot.track import Junction, Line, Region, Track, TrackError, TrackLocation, load_track_json, rasterize
from robot.tracks import SEEDED_TRACK_NAMES, TRACK_NAMES, make_track, resolve_track

__all__ = [
    "BRANCHES", "CameraSpec", "CarSpec", "ControllerConfig", "FamilyConfig", "Junction", "Line", "LineFollower",
    "LineSensorSpec", "Observation", "Region", "SEEDED_TRACK_NAMES", "SimConfig", "Simulator", "TRACK_NAMES",
    "Track", "TrackError", "TrackLocation", "controller_config", "load_track_json", "make_track", "procedural_track", "rasterize",
    "resolve_track",
]
