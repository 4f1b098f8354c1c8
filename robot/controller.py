"""A line-following controller that steers from the 8x12 camera (pure pursuit on the line pixels), with
the line sensors as a fallback, a seeded branch policy at forks, straight on through crossings, and
exploration noise.

Forks, merges and crossings all show the camera rows with two runs of line pixels. A fork's branch
grows out of the followed line on one side: the runs part toward the far edge from a stem in the row
below. A crossing's other line shows on both sides of the followed one (near rows on one side, far
rows on the other), or spans most of a row (near 90 degrees), or while it is still ahead comes in from
the side of the frame, converging with the followed line toward the far edge, as a merging line does.
Only a fork draws a branch; at crossings and merges the car keeps to the run that continues its line.

Why exploration: when the wheel command is a pure function of the frame, the action tells a predictor
nothing the frames did not already tell. An Ornstein-Uhlenbeck perturbation of the forward speed and
of the yaw rate (the wheel-speed difference), plus per-episode speed and gain draws, makes the
ego-motion vary independently of the image.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from robot.car import CarSpec
from robot.sensors import CameraSpec

BRANCHES = ("left", "right", "straight")


@functools.lru_cache(maxsize=4)
def _row_table(cols: int) -> list[tuple]:
    """For every row bit pattern: (pixels on, column sum, runs, leftmost run centre, rightmost run centre).
    Built once per process and width (every env's controller shares it; do not modify)."""
    table = np.zeros((1 << cols, 5))
    for code in range(1 << cols):
        bits = [(code >> c) & 1 for c in range(cols)]
        runs, start = [], None
        for c, b in enumerate(bits + [0]):
            if b and start is None:
                start = c
            elif not b and start is not None:
                runs.append((start + c - 1) / 2)
                start = None
        on = sum(bits)
        table[code] = (on, sum(c for c, b in enumerate(bits) if b), len(runs),
                       runs[0] if runs else 0.0, runs[-1] if runs else 0.0)
    return [tuple(row) for row in table.tolist()]


@functools.lru_cache(maxsize=4)
def _extent_table(cols: int) -> list[tuple[int, int]]:
    """For every row bit pattern: (leftmost, rightmost) pixel on, (0, -1) for an empty row."""
    return [((code & -code).bit_length() - 1, code.bit_length() - 1) if code else (0, -1) for code in range(1 << cols)]


@dataclass(frozen=True)
class ControllerConfig:
    """Gains, speeds, exploration noise and the branch policy of `LineFollower`."""

    cruise_speed_m_s: float = 0.25
    # Pure-pursuit gain: 1 steers exactly onto the arc through the target point; 1.4 halves the lag
    # of a 16 cm look-ahead in the 0.4 m curves (mean cross-track 0.65 cm instead of 0.8 cm, measured).
    gain: float = 1.4
    # Damping on the change of the target's lateral offset (s), against weaving.
    damping_s: float = 0.03
    # Per-episode multiplicative draws U(1 - x, 1 + x) of the cruise speed and the gain.
    speed_noise: float = 0.15
    gain_noise: float = 0.15
    # Ornstein-Uhlenbeck exploration: stationary std of the speed and yaw-rate perturbations, and
    # their correlation time. Zero std turns exploration off.
    ou_speed_std_m_s: float = 0.04
    ou_turn_std_rad_s: float = 0.35
    ou_time_constant_s: float = 0.5
    # Probabilities of taking the left / right / straight branch at a fork.
    branch_probs: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    # Line lost: creep forward while turning toward where it was last seen.
    lost_speed_m_s: float = 0.04
    lost_turn_rate_rad_s: float = 2.5
    # Steps without a fork in view after which the branch choice is forgotten.
    branch_memory_steps: int = 15
    # Steps after a crossing (or merge) was last in view during which the car keeps straight on and
    # draws no branch. Past a crossing its other line stays in view diverging like a fork's branch (for
    # ~30 steps at 40 degrees), so while a crossing is remembered any second run in view renews it.
    crossing_memory_steps: int = 15
    control_dt_s: float = 0.02

    def __post_init__(self) -> None:
        for name in ("cruise_speed_m_s", "gain", "control_dt_s", "ou_time_constant_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ControllerConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("speed_noise", "gain_noise"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"ControllerConfig.{name} must be in [0, 1), got {getattr(self, name)}")
        if self.crossing_memory_steps < 0:
            raise ValueError(f"ControllerConfig.crossing_memory_steps must be >= 0, got {self.crossing_memory_steps}")
        for name in ("ou_speed_std_m_s", "ou_turn_std_rad_s", "damping_s", "lost_speed_m_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"ControllerConfig.{name} must be >= 0, got {getattr(self, name)}")
        probs = self.branch_probs
        if len(probs) != 3 or min(probs) < 0 or abs(sum(probs) - 1) > 1e-6:
            raise ValueError(f"ControllerConfig.branch_probs must be 3 probabilities summing to 1, got {probs}")

    def without_noise(self) -> ControllerConfig:
        """The same controller with every random draw off (deterministic straight following)."""
        return replace(self, speed_noise=0.0, gain_noise=0.0, ou_speed_std_m_s=0.0, ou_turn_std_rad_s=0.0)


def controller_config(explore: bool) -> ControllerConfig:
    """The controller that drives the car in every command (linetracer-sim, -collect, -run):
    `ControllerConfig` defaults, with its exploration noise (`--explore`) or without."""
    cfg = ControllerConfig()
    return cfg if explore else cfg.without_noise()


@dataclass
class ControllerState:
    """What the controller remembers between steps (exposed for recorders)."""

    branch: str = "straight"
    branch_age: int = 0  # steps since a fork was last in view; the choice expires after branch_memory_steps
    at_fork: bool = False  # a fork in view (not a crossing or a merge)
    at_crossing: bool = False  # a crossing or a merge in view, or passed within crossing_memory_steps
    crossing_age: int = 1 << 30  # steps since a crossing or merge was last in view
    line_width_px: float = 3.0  # running mean of the followed line's width in rows it crosses alone
    last_offset_m: float = 0.0
    line_lost_steps: int = 0
    ou_speed_m_s: float = 0.0
    ou_turn_rad_s: float = 0.0
    speed_m_s: float = 0.25
    gain: float = 1.0
    target_cols: list[float] = field(default_factory=list)  # per row, the column last followed


class LineFollower:
    """Turns a camera frame (and line sensors) into wheel velocity commands (rad/s, left/right)."""

    def __init__(self, config: ControllerConfig | None = None, car: CarSpec | None = None,
                 camera: CameraSpec | None = None, seed: int = 0) -> None:
        self.config = config or ControllerConfig()
        self.car = car or CarSpec()
        self.camera = camera or CameraSpec()
        cam = self.camera
        self._pow = 1 << np.arange(cam.cols)  # (W,) bit weights of a row code
        self._table = _row_table(cam.cols)  # 2^W rows of 5
        self._single_run = frozenset(code for code, row in enumerate(self._table) if row[2] <= 1)  # no fork
        self._extent = _extent_table(cam.cols)  # 2^W (leftmost, rightmost)
        # A run this wide is a line across the frame (a 2.5 cm line crossing at more than ~70 degrees).
        self._wide_px = max(int(math.ceil(0.8 * cam.cols)), 2)
        foot = cam.footprint_car(cam.mount_m[2] + self.car.wheel_radius_m)  # (H, W, 2)
        # Along an image row the floor point moves linearly with the column: y = a_r + b_r * c.
        self._row_x = foot[:, :, 0].mean(axis=1).tolist()  # (H,) forward distance of each row
        self._row_a = foot[:, 0, 1].tolist()  # (H,)
        self._row_b = ((foot[:, -1, 1] - foot[:, 0, 1]) / max(cam.cols - 1, 1)).tolist()  # (H,)
        self._ou_decay = math.exp(-self.config.control_dt_s / self.config.ou_time_constant_s)
        self._ou_gain = math.sqrt(1 - self._ou_decay**2)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: new per-episode speed and gain draws, exploration at rest."""
        cfg = self.config
        self.rng = np.random.default_rng(seed)
        self.state = ControllerState(
            speed_m_s=cfg.cruise_speed_m_s * (1 + cfg.speed_noise * self.rng.uniform(-1, 1)),
            gain=cfg.gain * (1 + cfg.gain_noise * self.rng.uniform(-1, 1)),
            target_cols=[(self.camera.cols - 1) / 2] * self.camera.rows,
        )

    def _choose_branch(self) -> str:
        return BRANCHES[int(self.rng.choice(3, p=self.config.branch_probs))]

    def _explore(self) -> tuple[float, float]:
        """Advance the OU perturbations one step; returns (speed, yaw-rate) offsets."""
        cfg, st = self.config, self.state
        if cfg.ou_speed_std_m_s == 0 and cfg.ou_turn_std_rad_s == 0:
            return 0.0, 0.0
        noise = self.rng.standard_normal(2).tolist()
        a, b = self._ou_decay, self._ou_gain
        st.ou_speed_m_s = a * st.ou_speed_m_s + b * cfg.ou_speed_std_m_s * noise[0]
        st.ou_turn_rad_s = a * st.ou_turn_rad_s + b * cfg.ou_turn_std_rad_s * noise[1]
        return st.ou_speed_m_s, st.ou_turn_rad_s

    def act(self, image: np.ndarray, line_sensors: np.ndarray) -> np.ndarray:
        """Wheel velocity command (2,) in rad/s for the frame just captured.

        Each image row is one 12-bit code looked up in a table of its runs, so the per-row work is a
        few Python scalar operations (cheaper than numpy on 8 values).
        """
        cfg, st = self.config, self.state
        codes = (image @ self._pow).tolist()  # (H,) one bit per pixel
        rows = list(map(self._table.__getitem__, codes))  # per row (on, colsum, runs, l, r)
        dv, dw = self._explore()
        if not any(codes):
            return self._lost(line_sensors, dv)
        st.line_lost_steps = 0
        multi = not self._single_run.issuperset(codes)
        wide = max(row[0] for row in rows) >= self._wide_px
        remembered = st.crossing_age <= cfg.crossing_memory_steps
        if wide or (multi and (remembered or self._crossing_in_view(codes, rows))):
            st.crossing_age = 0
        else:
            st.crossing_age += 1
        st.at_crossing = st.crossing_age <= cfg.crossing_memory_steps
        st.at_fork = multi and not st.at_crossing
        if not multi and not st.at_crossing:
            widths = [on for on, _, runs, _, _ in rows if runs == 1]
            if widths:
                st.line_width_px += 0.1 * (sum(widths) / len(widths) - st.line_width_px)
        if st.at_fork:
            if st.branch_age >= cfg.branch_memory_steps:
                st.branch = self._choose_branch()
            st.branch_age = 0
        else:
            st.branch_age += 1
        branch = "straight" if st.at_crossing else st.branch
        targets = st.target_cols
        sum_x = sum_y = 0.0
        n = 0
        # Through a crossing, rows where the two lines overlap (a run wider than the line) would pull
        # the aim toward the other line.
        overlap_px = st.line_width_px + 1.5 if st.at_crossing else math.inf
        for r, (on, colsum, runs, left, right) in enumerate(rows):
            # At a fork only the rows where the branches have separated steer: averaging in the rows
            # where they still overlap would aim between the branches and miss the chosen one.
            if not on or (st.at_fork and runs < 2) or (runs == 1 and on > overlap_px):
                continue
            if runs > 1:
                if branch == "left":
                    centre = left
                elif branch == "right":
                    centre = right
                else:  # the run that continues the line followed so far
                    centre = left if abs(left - targets[r]) <= abs(right - targets[r]) else right
            else:
                centre = colsum / on
            targets[r] = centre
            sum_x += self._row_x[r]
            sum_y += self._row_a[r] + self._row_b[r] * centre
            n += 1
        if n == 0:  # every row shows the crossing's overlap: hold the last aim, straight on
            return self._hold(dv, dw)
        x_t, y_t = sum_x / n, sum_y / n
        d_offset = (y_t - st.last_offset_m) / cfg.control_dt_s
        st.last_offset_m = y_t
        speed = st.speed_m_s + dv
        curvature = st.gain * 2 * y_t / (x_t * x_t + y_t * y_t)
        yaw_rate = speed * curvature + cfg.damping_s * speed * 2 * d_offset / (x_t * x_t) + dw
        return self.car.wheel_velocity(speed, yaw_rate)

    def _crossing_in_view(self, codes: list[int], rows: list[tuple]) -> bool:
        """Whether the runs in view are a crossing's or a merge's (not a fork's): see the module docstring.

        The followed line is traced from the near edge up, row by row, as the run nearest the one
        below it; the other run's side and distance from it are compared across rows."""
        ref = self.state.target_cols[-1]
        sides, seps = set(), []  # seps: (row, other run's column, distance), nearest row first
        for r in range(len(rows) - 1, -1, -1):
            on, colsum, runs, left, right = rows[r]
            if runs >= 3:
                return True
            if runs == 2:
                followed, other = (left, right) if abs(left - ref) <= abs(right - ref) else (right, left)
                sides.add(other > followed)
                seps.append((r, other, abs(other - followed)))
                ref = followed
            elif runs == 1:
                ref = colsum / on
        if len(sides) > 1:
            return True
        if seps[0][2] > seps[-1][2] + 1.0:  # the runs converge toward the far edge
            return True
        r, other, _ = seps[0]
        if r + 1 < len(codes) and codes[r + 1] and rows[r + 1][2] == 1:
            lo, hi = self._extent[codes[r + 1]]
            return not lo - 1.5 <= other <= hi + 1.5  # no stem below that the other run grows out of
        return False

    def _hold(self, dv: float, dw: float) -> np.ndarray:
        """Keep the last aim (used while the crossing's overlap fills the frame)."""
        st = self.state
        speed = st.speed_m_s + dv
        x_t = sum(self._row_x) / len(self._row_x)
        y_t = st.last_offset_m
        curvature = st.gain * 2 * y_t / (x_t * x_t + y_t * y_t)
        return self.car.wheel_velocity(speed, speed * curvature + dw)

    def _lost(self, line_sensors: np.ndarray, dv: float) -> np.ndarray:
        cfg, st = self.config, self.state
        st.line_lost_steps += 1
        st.at_fork = False
        left, centre, right = (int(v) for v in line_sensors)
        if left or centre or right:
            side = left - right
        else:
            side = 1 if st.last_offset_m >= 0 else -1
        speed = cfg.lost_speed_m_s + (0.05 if centre else 0.0)
        return self.car.wheel_velocity(speed, side * cfg.lost_turn_rate_rad_s)
