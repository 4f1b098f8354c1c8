"""The simulator: one PyBullet client with the floor, the track and the car; a control step of 0.02 s.

Physics runs at 1/250 s, five substeps per control step (the paper samples every 0.02 s). Each
`Simulator` owns its `BulletClient` (DIRECT by default, GUI on request) and its temporary directory,
so several coexist in one process and in parallel processes.
"""

from __future__ import annotations

import logging
import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from robot.car import LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT, CASTER_JOINT, CarSpec, car_urdf, shipped_urdf_path
from robot.floor import write_floor
from robot.probe import FloorProbe, probe_points_car
from robot.sensors import CameraSpec, LineSensorSpec
from robot.track import DEFAULT_RASTER_RES_M, Track, TrackRaster, rasterize

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimConfig:
    """Simulation timing, the car, its sensors, and how the floor is painted."""

    physics_dt_s: float = 1 / 250
    control_dt_s: float = 0.02
    car: CarSpec = field(default_factory=CarSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    line_sensors: LineSensorSpec = field(default_factory=LineSensorSpec)
    raster_res_m: float = DEFAULT_RASTER_RES_M
    gui: bool = False
    # Bullet's default is 50; 10 iterations already hold a 0.5 kg car on a plane at this timestep.
    solver_iterations: int = 10

    def __post_init__(self) -> None:
        if not self.physics_dt_s > 0:
            raise ValueError(f"SimConfig.physics_dt_s must be positive, got {self.physics_dt_s}")
        ratio = self.control_dt_s / self.physics_dt_s
        if self.control_dt_s <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(
                f"SimConfig.control_dt_s must be a positive multiple of physics_dt_s, got {self.control_dt_s}"
            )
        if not 0.0002 <= self.raster_res_m <= 0.01:
            raise ValueError(f"SimConfig.raster_res_m must be in [0.0002, 0.01] m, got {self.raster_res_m}")
        if self.solver_iterations < 1:
            raise ValueError(f"SimConfig.solver_iterations must be >= 1, got {self.solver_iterations}")

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt_s / self.physics_dt_s))


class Observation(NamedTuple):
    """What the car senses at one control step, plus ground truth the recorder keeps. (A NamedTuple:
    made every control step, and a third of the cost of a frozen dataclass to build.)"""

    image: np.ndarray  # (rows, cols) uint8 in {0, 1}
    line_sensors: np.ndarray  # (3,) uint8 left, centre, right
    wheel_vel_rad_s: np.ndarray  # (2,) float64 measured left, right
    pose: np.ndarray  # (3,) x_m, y_m, yaw_rad
    time_s: float


class Simulator:
    """A line-tracer car on a track. `step(cmd)` applies wheel velocities for one control period."""

    def __init__(self, track: Track, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        cfg = self.config
        self._tmp = Path(tempfile.mkdtemp(prefix="linetracer-sim-"))
        self.client = bullet_client.BulletClient(connection_mode=pybullet.GUI if cfg.gui else pybullet.DIRECT)
        if cfg.car == CarSpec():
            self._urdf = shipped_urdf_path()
        else:
            self._urdf = self._tmp / "car.urdf"
            self._urdf.write_text(car_urdf(cfg.car))
        self._cam_origin = np.array(cfg.camera.mount_m)  # (3,) car frame
        self.track: Track | None = None
        self.raster: TrackRaster | None = None
        self._floor_painted = False
        self._saved: tuple[tuple[float, float, float], int] | None = None  # (start pose, PyBullet state id)
        self.time_s = 0.0
        self.set_track(track)

    # --- world set-up --------------------------------------------------------------------------
    def set_track(self, track: Track, pose: tuple[float, float, float] | None = None) -> None:
        """Switch to `track` (rasterised once) and reset the car onto its start pose (or `pose`)."""
        if track is not self.track:
            self._forget_saved_state()  # the start pose it was saved at belongs to the old track
            self.track = track
            self.raster = rasterize(track, self.config.raster_res_m)
            self._build_probe()
        self.reset(pose)

    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Put the car at `pose` (the track's start pose by default) in a world that holds nothing of
        earlier episodes.

        The first reset at a pose builds the world from scratch and lets the car settle; PyBullet's
        saved state of that moment (body states, joint states and the contact points it warm-starts
        from) then stands in for the rebuild at the next reset at the same pose: 0.1 ms instead of
        5-8 ms, and the same trajectories bit for bit (tests/robot check it against fresh worlds).
        """
        x, y, yaw = self.track.start_pose if pose is None else pose
        key = (float(x), float(y), float(yaw))
        if self._saved is not None and self._saved[0] == key:
            self.client.restoreState(stateId=self._saved[1])
            self.command(np.zeros(2))  # motor targets are not part of the saved state
            self.time_s = 0.0
            return
        self._rebuild(key)
        self._saved = (key, self.client.saveState())

    def _forget_saved_state(self) -> None:
        """Drop the saved start state (the world is about to gain or lose bodies, or be rebuilt)."""
        if self._saved is not None:
            self.client.removeState(self._saved[1])
            self._saved = None

    def _rebuild(self, pose: tuple[float, float, float]) -> None:
        """Build the world from scratch with the car at `pose` and let it settle onto its wheels."""
        c, cfg = self.client, self.config
        self._saved = None  # resetSimulation drops every saved state
        c.resetSimulation()
        c.setGravity(0, 0, -9.81)
        c.setTimeStep(cfg.physics_dt_s)
        c.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, deterministicOverlappingPairs=1)
        if cfg.gui:
            c.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        self.floor_id = c.createMultiBody(baseMass=0, baseCollisionShapeIndex=plane)
        self._floor_painted = False
        if cfg.gui:
            self._paint_floor()
        x, y, yaw = pose
        self.car_id = c.loadURDF(
            str(self._urdf), [x, y, cfg.car.wheel_radius_m], c.getQuaternionFromEuler([0, 0, yaw]),
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        joints = {c.getJointInfo(self.car_id, j)[1].decode(): j for j in range(c.getNumJoints(self.car_id))}
        missing = {LEFT_WHEEL_JOINT, RIGHT_WHEEL_JOINT, CASTER_JOINT} - set(joints)
        if missing:
            raise RuntimeError(f"{self._urdf}: URDF lacks joints {sorted(missing)}")
        self._wheels = [joints[LEFT_WHEEL_JOINT], joints[RIGHT_WHEEL_JOINT]]
        for j in self._wheels:
            c.changeDynamics(self.car_id, j, lateralFriction=cfg.car.wheel_friction)
        c.changeDynamics(
            self.car_id, joints[CASTER_JOINT], lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0
        )
        c.changeDynamics(self.floor_id, -1, lateralFriction=1.0)
        self._forces = [cfg.car.max_wheel_torque_nm] * 2
        self._com_offset = np.array(c.getDynamicsInfo(self.car_id, -1)[3])  # (3,) COM in the car frame
        self._com_xy = (float(self._com_offset[0]), float(self._com_offset[1]))
        # Bound once: BulletClient builds a partial per attribute access, which the hot path avoids.
        self._step_sim = c.stepSimulation
        self._motor = c.setJointMotorControlArray
        self._base_pose = c.getBasePositionAndOrientation
        self._joint_states = c.getJointStates
        self.command(np.zeros(2))
        self.time_s = 0.0
        # Let the car settle onto its wheels before the first frame.
        for _ in range(cfg.substeps * 5):
            self._step_sim()

    def _paint_floor(self) -> None:
        if self._floor_painted:
            return
        c = self.client
        # A body added after the save: the saved state no longer matches the world's bodies.
        self._forget_saved_state()
        obj, png = write_floor(self.raster, self._tmp)
        visual = c.createVisualShape(pybullet.GEOM_MESH, fileName=str(obj))
        body = c.createMultiBody(baseMass=0, baseVisualShapeIndex=visual, basePosition=[0, 0, 0.0005])
        c.changeVisualShape(body, -1, textureUniqueId=c.loadTexture(str(png)), rgbaColor=[1, 1, 1, 1])
        self._floor_painted = True

    # --- control step ----------------------------------------------------------------------------
    def command(self, wheel_vel_rad_s: np.ndarray) -> np.ndarray:
        """Set the wheel velocity targets (rad/s, left/right), clipped to the car's limit; returns them."""
        limit = self.config.car.max_wheel_vel_rad_s
        cmd = np.clip(np.asarray(wheel_vel_rad_s, dtype=np.float64), -limit, limit)
        self._motor(self.car_id, self._wheels, pybullet.VELOCITY_CONTROL,
                    targetVelocities=cmd.tolist(), forces=self._forces)
        return cmd

    def step(self, wheel_vel_rad_s: np.ndarray) -> np.ndarray:
        """Hold `wheel_vel_rad_s` for one control period (5 physics substeps); returns the clipped command."""
        cmd = self.command(wheel_vel_rad_s)
        for _ in range(self.config.substeps):
            self._step_sim()
        self.time_s += self.config.control_dt_s
        return cmd

    # --- sensing --------------------------------------------------------------------------------
    # Sensing is one lookup of car-frame probe points, moved by the planar pose, in the boolean raster
    # (`robot.probe`); `robot.view.FloorView` reads other floors with the same points.
    def _build_probe(self) -> None:
        cfg = self.config
        probe = FloorProbe(self.raster.cells, self.raster.origin_m, self.raster.res_m,
                           probe_points_car(cfg.camera, cfg.line_sensors, cfg.car))
        # Bound once: (x, y, yaw) -> (K,) uint8, which probe points (camera pixels, then sensors) see line.
        self._probe_floor = probe.read
        self._image_shape = (cfg.camera.rows, cfg.camera.cols)
        self._pixels = cfg.camera.rows * cfg.camera.cols

    def _planar_pose(self) -> tuple[float, float, float, tuple]:
        # PyBullet reports the base's centre of mass; the car frame is the axle midpoint behind it.
        pos, q = self._base_pose(self.car_id)
        yaw = math.atan2(2 * (q[3] * q[2] + q[0] * q[1]), 1 - 2 * (q[1] * q[1] + q[2] * q[2]))
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = self._com_xy
        return pos[0] - (c * lx - s * ly), pos[1] - (s * lx + c * ly), yaw, q

    def read_line_sensors(self) -> np.ndarray:
        """(3,) uint8: left, centre, right sensor over the line."""
        x, y, yaw, _ = self._planar_pose()
        return self._probe_floor(x, y, yaw)[-3:]

    def pose(self) -> np.ndarray:
        """(x_m, y_m, yaw_rad) of the axle midpoint."""
        x, y, yaw, _ = self._planar_pose()
        return np.array([x, y, yaw])

    def wheel_velocity(self) -> np.ndarray:
        """Measured wheel velocities (rad/s, left/right)."""
        states = self._joint_states(self.car_id, self._wheels)
        return np.array([states[0][1], states[1][1]])

    def observe(self) -> Observation:
        """Camera, line sensors, wheel velocities and pose from one read of the car's state."""
        x, y, yaw, _ = self._planar_pose()
        hits = self._probe_floor(x, y, yaw)
        n = self._pixels
        states = self._joint_states(self.car_id, self._wheels)
        return Observation(hits[:n].reshape(self._image_shape), hits[n:], np.array((states[0][1], states[1][1])),
                           np.array((x, y, yaw)), self.time_s)

    # --- rendering (visualisation and the camera-agreement check) -----------------------------
    def camera_view(self) -> tuple[list[float], list[float]]:
        """PyBullet view and projection matrices of the car's camera at its current (full 3D) pose."""
        pos, quat = self._base_pose(self.car_id)
        rot = np.asarray(self.client.getMatrixFromQuaternion(quat)).reshape(3, 3)
        pos = np.asarray(pos) - rot @ self._com_offset  # the car frame, not the centre of mass
        cam = self.config.camera
        forward, _right, up = (rot @ v for v in cam.axes_car())
        eye = pos + rot @ self._cam_origin
        view = self.client.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist())
        proj = self.client.computeProjectionMatrixFOV(math.degrees(cam.fov_v_rad), cam.aspect, 0.01, 2.0)
        return view, proj

    def render_camera(self, scale: int = 1) -> np.ndarray:
        """PyBullet's own render of the camera view at `scale` x (rows, cols), (H, W, 3) uint8 RGB."""
        self._paint_floor()
        cam = self.config.camera
        view, proj = self.camera_view()
        w, h = cam.cols * scale, cam.rows * scale
        _, _, rgba, _, _ = self.client.getCameraImage(
            w, h, view, proj, shadow=0, lightDirection=[0, 0, 1], renderer=pybullet.ER_TINY_RENDERER
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3]

    def render_topdown(self, width: int = 480, height: int = 360, extent_m: float = 1.0) -> np.ndarray:
        """A top-down view centred on the car showing `extent_m` of floor across, (H, W, 3) uint8 RGB."""
        self._paint_floor()
        x, y, yaw = self.pose()
        view = self.client.computeViewMatrix([x, y, 3.0], [x, y, 0.0], [math.cos(yaw), math.sin(yaw), 0])
        fov = math.degrees(2 * math.atan(extent_m / 2 / 3.0 / (width / height)))
        proj = self.client.computeProjectionMatrixFOV(fov, width / height, 0.1, 5.0)
        _, _, rgba, _, _ = self.client.getCameraImage(width, height, view, proj, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        """Release the physics client and delete the temporary directory."""
        if getattr(self, "client", None) is not None:
            try:
                self.client.disconnect()
            except pybullet.error:
                pass
            self.client = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to release
            pass
