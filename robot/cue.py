"""The cue-delay task: a closed loop with long straights on which cue -> probe mark pairs lie one after
another (issue 19, item 1).

A pair is two marks (`robot.marks.Mark`) beside the line on the same side: a cue, and D control steps
further at the car's cruising speed a probe. Which side a pair's cue is on is drawn per episode
(`draw_sides`); its probe follows it. Pairs do not interleave: the next cue enters the camera's view only
after the previous probe has left it, so the only way to predict a probe's side is to remember its own
cue. The *twin* of a track (`twin`) has every mark on the other side; the controller does not react to
marks, so a drive and its twin have the same poses and actions, and the twin's frames are the drive's
poses read through the twin's floor (`robot.view.FloorView`).

Why the controller does not react:
- The marks lie beyond the line sensors' reach (`check_layout`): the inner edge 3.5 cm off the
  centreline, the sensors 1.5 cm, and the car strays at most 1.4 cm off the line on a straight when it
  is driven with `cue_controller_config` (measured; the default exploration's yaw-rate noise, 0.35 rad/s,
  makes it stray 4.2 cm, further than a mark inside the camera's 6 cm half-width can be from the sensors).
- In the camera a mark is a second run of pixels that no stem below grows out of: `LineFollower` takes it
  for a crossing and keeps to the run that continues its line, the same run, to the bit, whichever side
  the mark is on (tests/robot/test_cue.py drives both sides and compares).
- Marks lie only where the line is straight from before the camera sees them (the car has settled after
  the corner) until the sensors have passed them (before the car turns into the next corner).

`cue_delay_track(seed, config)` is the built-in track `cue_delay` (`robot.tracks.make_track`): the loop, the
pairs' places and delays and a default draw of sides, all from the seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from collections.abc import Sequence

import numpy as np

from robot.controller import ControllerConfig, controller_config
from robot.family import _Reject, _rounded_polygon, turn_radii_m
from robot.marks import Mark, mark_corners
from robot.sim import SimConfig
from robot.track import Line, Track, TrackError, check_floor_size

TRACK_NAME = "cue_delay"
# The exploration's yaw-rate noise the task is driven with (ControllerConfig.ou_turn_std_rad_s is 0.35):
# measured on the base track's straights over 8 seeds x 4000 steps, the camera's centre then strays at most
# 1.37 cm off the line and the outer line sensor reaches 2.64 cm (0.15 rad/s: 1.88 / 3.11 cm; 0.35: 4.2 /
# 4.65 cm). The speed noise and the per-episode speed and gain draws are the default ones.
CUE_OU_TURN_STD_RAD_S = 0.1
# Kept between the line sensors' reach and a mark's inner edge (2.5 raster cells).
SENSOR_CLEARANCE_M = 0.005
# A line is straight where the circle through neighbouring vertices is wider than this.
STRAIGHT_RADIUS_M = 20.0
_SAMPLE_M = 0.01  # the loop's point spacing (robot.family's rounded polygons)
_SIDES_STREAM = 1  # the default sides come from a stream of their own: the layout does not depend on them
_ATTEMPTS = 200


def cue_controller_config(explore: bool = True) -> ControllerConfig:
    """The controller a cue-delay track is driven with: `robot.controller_config(explore)` with the
    yaw-rate exploration noise lowered to `CUE_OU_TURN_STD_RAD_S`, so the car stays within
    `CueDelayConfig.tracking_envelope_m` of the line on the straights where the marks lie."""
    cfg = controller_config(explore)
    return replace(cfg, ou_turn_std_rad_s=CUE_OU_TURN_STD_RAD_S) if explore else cfg


def _check_range(name: str, value: tuple, lo: float, hi: float) -> None:
    ok = (isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)
          and all(math.isfinite(v) for v in value) and lo <= value[0] <= value[1] <= hi)
    if not ok:
        raise ValueError(f"CueDelayConfig.{name} must be a (lo, hi) tuple with {lo} <= lo <= hi <= {hi}, got {value!r}")


def _check_number(name: str, value: float, lo: float, hi: float) -> None:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"CueDelayConfig.{name} must be in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class CueDelayConfig:
    """The cue-delay task's pairs, marks and loop. Lengths in metres along or across the line."""

    delays_steps: tuple[int, ...] = (10, 25, 50, 100)
    """Cue-to-probe delays, control steps of 0.02 s (0.2-2 s); `pairs_per_delay` pairs of each per lap."""
    pairs_per_delay: int = 2
    """Pairs of each delay on one lap, in an order drawn from the seed."""
    step_m: float = 0.00514
    """Distance the car drives in one control step at its cruising speed: the controller commands 0.25 m/s
    and drives 0.2567-0.2572 m/s on straights (noise-free; its speed draws average the same); a probe lies
    delay x step_m further than its cue."""
    mark_length_m: float = 0.03
    """Along the line: 3 camera rows, in view (8 cm footprint + 3 cm) for 21 steps."""
    mark_inner_m: float = 0.035
    """Inner edge's distance from the centreline: the sensors (1.5 cm) plus `tracking_envelope_m` plus
    SENSOR_CLEARANCE_M."""
    mark_outer_m: float = 0.06
    """Outer edge's distance from the centreline: the camera's half-width (6 cm)."""
    tracking_envelope_m: float = 0.015
    """The most the car's camera centre and line sensors stray sideways off the line on a straight with
    `cue_controller_config` (measured 1.37 cm); `check_layout` keeps the marks beyond the sensors' reach and
    inside the camera's view by this much."""
    pair_gap_m: float = 0.05
    """Least distance the car drives between a probe leaving the camera's view and the next cue entering it."""
    settle_m: float = 0.25
    """The car's axle drives this far on the straight before its camera sees a mark: it settles within
    0.15 m after a corner (measured, noise-free and with `cue_controller_config`)."""
    approach_m: float = 0.15
    """The axle is still this far before the next corner when the line sensors pass a mark's end: the car
    begins to turn about 0.1 m before it (measured)."""
    line_width_m: float = 0.025
    """Width of the solid line."""
    corners: tuple[int, int] = (4, 5)
    """Corners of the loop, uniform over the integers lo..hi."""
    loop_radius_m: tuple[float, float] = (1.3, 1.9)
    """Distance of the loop's corners from its centre (before stretching it up to 1.4 times along one axis)."""
    corner_radius_m: tuple[float, float] = (0.35, 0.6)
    """Radius of each corner's arc (the controller follows 0.3 m turns)."""

    def __post_init__(self) -> None:
        d = self.delays_steps
        if not (isinstance(d, tuple) and d and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 1000
                                                   for v in d) and len(set(d)) == len(d)):
            raise ValueError(f"CueDelayConfig.delays_steps must be distinct ints in [1, 1000], got {d!r}")
        if isinstance(self.pairs_per_delay, bool) or not isinstance(self.pairs_per_delay, int) or not 1 <= self.pairs_per_delay <= 20:
            raise ValueError(f"CueDelayConfig.pairs_per_delay must be an int in [1, 20], got {self.pairs_per_delay!r}")
        _check_number("step_m", self.step_m, 0.001, 0.02)
        _check_number("mark_length_m", self.mark_length_m, 0.01, 0.1)
        _check_number("line_width_m", self.line_width_m, 0.01, 0.04)
        _check_number("mark_inner_m", self.mark_inner_m, self.line_width_m / 2 + 0.005, 0.2)
        _check_number("mark_outer_m", self.mark_outer_m, self.mark_inner_m + 0.005, 0.2)
        _check_number("tracking_envelope_m", self.tracking_envelope_m, 0.0, 0.05)
        for name in ("pair_gap_m", "settle_m", "approach_m"):
            _check_number(name, getattr(self, name), 0.0, 2.0)
        c = self.corners
        if not (isinstance(c, tuple) and len(c) == 2 and all(isinstance(v, int) for v in c) and 3 <= c[0] <= c[1] <= 8):
            raise ValueError(f"CueDelayConfig.corners must be a (lo, hi) tuple of ints with 3 <= lo <= hi <= 8, got {c!r}")
        _check_range("loop_radius_m", self.loop_radius_m, 0.5, 10.0)
        _check_range("corner_radius_m", self.corner_radius_m, 0.3, 2.0)

    @classmethod
    def from_dict(cls, stored: dict) -> CueDelayConfig:
        """The inverse of `to_dict` (JSON lists back to tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()})

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass(frozen=True)
class _View:
    """The camera's footprint and the line sensors in the car frame, from a `SimConfig`."""

    near_m: float  # the footprint's near and far edges ahead of the axle
    far_m: float
    half_width_m: float  # the footprint's half-width
    outer_pixel_m: float  # the outermost pixel centre's distance from the car's axis
    sensor_x_m: float
    sensor_reach_m: float  # the outer sensors' distance from the car's axis

    @staticmethod
    def of(sim: SimConfig) -> _View:
        cam = sim.camera
        foot = cam.footprint_car(cam.mount_m[2] + sim.car.wheel_radius_m)  # (H, W, 2)
        pitch_x = abs(float(foot[0, 0, 0] - foot[-1, 0, 0])) / max(cam.rows - 1, 1)
        pitch_y = abs(float(foot[0, 0, 1] - foot[0, -1, 1])) / max(cam.cols - 1, 1)
        sensors = sim.line_sensors.points_car()
        return _View(near_m=float(foot[..., 0].min()) - pitch_x / 2, far_m=float(foot[..., 0].max()) + pitch_x / 2,
                     half_width_m=float(np.abs(foot[..., 1]).max()) + pitch_y / 2,
                     outer_pixel_m=float(np.abs(foot[..., 1]).max()),
                     sensor_x_m=float(sensors[:, 0].max()), sensor_reach_m=float(np.abs(sensors[:, 1]).max()))


# --- the track kind ---------------------------------------------------------------------------------------
def _loop_corners(rng: np.random.Generator, cfg: CueDelayConfig) -> np.ndarray:
    """The corners of a convex loop around the origin, stretched and turned, either way round."""
    n = int(rng.integers(cfg.corners[0], cfg.corners[1] + 1))
    size = rng.uniform(*cfg.loop_radius_m)
    theta = 2 * np.pi * (np.arange(n) + rng.uniform(-0.1, 0.1, size=n)) / n
    r = size * rng.uniform(0.9, 1.0, size=n)
    stretch = rng.uniform(1.0, 1.4)
    xy = np.stack([stretch * r * np.cos(theta), r * np.sin(theta) / stretch], axis=1)
    turn = rng.uniform(0, 2 * np.pi)
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    xy = xy @ rot.T
    return xy[::-1].copy() if rng.uniform() < 0.5 else xy


def _straight_spans(points: np.ndarray, straights: list[tuple[int, int]]) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Arc length along the closed polyline at every point and back at the first (K+1,), and the (start,
    end) arc lengths of each straight part (point index ranges from `_rounded_polygon`)."""
    closed = np.vstack([points, points[:1]])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])  # (K+1,)
    return cum, [(float(cum[lo]), float(cum[hi])) for lo, hi in straights]


def _place_pairs(rng: np.random.Generator, cfg: CueDelayConfig, view: _View,
                 spans: list[tuple[float, float]]) -> list[tuple[float, int]] | None:
    """(cue arc length, delay) of every pair, in order along the line; None when they do not fit.

    The pairs, in an order drawn from `rng`, each go to a straight they still fit on, drawn with odds
    proportional to its free length (so they spread round the lap); on each straight the free length
    left is cut at uniform random points into the gaps before, between and after its pairs."""
    # Straight line needed before and after a mark (check_layout's rule), plus a line sample (1 cm) so
    # that a mark never ends its straight zone at the vertex where the arc meets the straight.
    before = view.far_m + cfg.settle_m + _SAMPLE_M
    after = cfg.approach_m - view.sensor_x_m + _SAMPLE_M
    spacing = (view.far_m - view.near_m) + cfg.pair_gap_m  # a probe's end to the next cue, at least
    room = [max(hi - lo - before - after, 0.0) for lo, hi in spans]  # (J,) usable length
    used = [0.0] * len(spans)
    groups: list[list[int]] = [[] for _ in spans]
    for delay in rng.permutation(np.repeat(np.array(cfg.delays_steps), cfg.pairs_per_delay)).tolist():
        extent = delay * cfg.step_m + cfg.mark_length_m  # the cue's start to the probe's end
        need = [extent + (spacing if groups[j] else 0.0) for j in range(len(spans))]
        free = np.array([room[j] - used[j] - need[j] for j in range(len(spans))])
        fits = np.flatnonzero(free >= 0)
        if not len(fits):
            return None
        weights = free[fits] + 1e-6
        j = int(fits[rng.choice(len(fits), p=weights / weights.sum())])
        groups[j].append(int(delay))
        used[j] += need[j]
    placed = []
    for j, delays in enumerate(groups):
        if not delays:
            continue
        cuts = np.sort(rng.uniform(0.0, room[j] - used[j], size=len(delays)))
        s = spans[j][0] + before
        for k, delay in enumerate(delays):
            start = s + cuts[k]
            placed.append((float(start), delay))
            s += delay * cfg.step_m + cfg.mark_length_m + spacing
    return placed


def cue_delay_track(seed: int, config: CueDelayConfig = CueDelayConfig(), sim: SimConfig | None = None) -> Track:
    """The cue-delay track drawn from `seed` (same seed, same track): a closed loop of 4-5 straights
    joined by arcs, the pairs laid along the straights, and a default draw of sides (replace it per
    episode with `draw_sides`). `sim` supplies the sensor geometry the layout keeps clear of (default
    `SimConfig()`). `TrackError` when the pairs do not fit on any loop in 200 attempts."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"cue_delay track seed must be an int >= 0, got {seed!r}")
    view = _View.of(sim or SimConfig())
    rng = np.random.default_rng(int(seed))
    for _ in range(_ATTEMPTS):
        corners = _loop_corners(rng, config)
        radii = rng.uniform(*config.corner_radius_m, size=len(corners))
        try:
            points, straights, _ = _rounded_polygon(corners, radii)
        except _Reject:
            continue
        # Start at the longest straight's beginning: s = 0 there, the car aligned with the line.
        first = max(range(len(straights)), key=lambda i: straights[i][1] - straights[i][0])
        shift = straights[first][0]
        points = np.roll(points, -shift, axis=0)
        n = len(points)
        straights = [((lo - shift) % n, (lo - shift) % n + (hi - lo)) for lo, hi in straights]
        straights = sorted(straights)
        cum, spans = _straight_spans(points, straights)
        placed = _place_pairs(rng, config, view, spans)
        if placed is None:
            continue
        break
    else:
        raise TrackError(f"cue_delay track seed {seed}: {len(config.delays_steps) * config.pairs_per_delay} pairs do not "
                         f"fit on the straights of any loop ({_ATTEMPTS} attempts); ask for fewer pairs_per_delay or "
                         "a larger loop_radius_m")
    side_rng = np.random.default_rng((int(seed), _SIDES_STREAM))
    sides = side_rng.choice(np.array([1, -1]), size=len(placed)).tolist()
    marks = []
    for pair, ((s0, delay), side) in enumerate(zip(placed, sides)):
        kw = dict(pair=pair, side=int(side), line="main", length_m=config.mark_length_m, inner_m=config.mark_inner_m,
                  outer_m=config.mark_outer_m, delay_steps=delay)
        marks.append(Mark(role="cue", s_m=s0, **kw))
        marks.append(Mark(role="probe", s_m=s0 + delay * config.step_m, **kw))
    heading = points[1] - points[0]
    drawn = {
        "seed": int(seed), "corners": len(corners), "corner_radius_m": [round(float(r), 4) for r in radii],
        "lap_m": round(float(cum[-1]), 4), "pairs": len(placed), "delays_steps": [d for _, d in placed],
        "family": config.to_dict(),
    }
    return Track(name=TRACK_NAME, lines=(Line("main", points, closed=True, width_m=config.line_width_m),),
                 start_pose=(float(points[0, 0]), float(points[0, 1]), math.atan2(heading[1], heading[0])),
                 main_line="main", drawn=drawn, marks=tuple(marks))


# --- sides per episode and twins --------------------------------------------------------------------------
def pair_ids(track: Track) -> tuple[int, ...]:
    """The track's pairs, in increasing order."""
    return tuple(sorted({m.pair for m in track.marks}))


def cue_sides(track: Track) -> tuple[int, ...]:
    """Each pair's cue side (+1 left, -1 right), in the order of `pair_ids`."""
    side = {m.pair: m.side for m in track.marks if m.role == "cue"}
    return tuple(side[p] for p in pair_ids(track))


def with_sides(track: Track, sides: Sequence[int]) -> Track:
    """`track` with each pair's cue on `sides[k]` (+1 left, -1 right; k in the order of `pair_ids`) and
    every mark of the pair (its probe) on its cue's side."""
    pairs = pair_ids(track)
    sides = [int(s) for s in sides]
    if len(sides) != len(pairs) or any(s not in (1, -1) for s in sides):
        raise ValueError(f"with_sides: need one side in (+1, -1) per pair ({len(pairs)}), got {sides}")
    side_of = dict(zip(pairs, sides))
    return replace(track, marks=tuple(m.with_side(side_of[m.pair]) for m in track.marks))


def twin(track: Track) -> Track:
    """`track` with every mark on the other side of its line."""
    return replace(track, marks=tuple(m.flipped() for m in track.marks))


def draw_sides(track: Track, rng: np.random.Generator) -> tuple[Track, Track]:
    """(the track with each pair's cue side drawn from `rng`, fair and independent, its twin)."""
    drawn = with_sides(track, rng.choice(np.array([1, -1]), size=len(pair_ids(track))).tolist())
    return drawn, twin(drawn)


# --- the layout rules -------------------------------------------------------------------------------------
def _straight_between(line: Line, s_lo: float, s_hi: float) -> bool:
    """Whether `line` is straight (every vertex's turn radius >= STRAIGHT_RADIUS_M) over arc lengths
    s_lo..s_hi (a closed line's arc length wraps)."""
    v = line.vertices_m
    pts = v[:-1] if line.closed else v
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(v, axis=0), axis=1))])[: len(pts)]  # (K,)
    radii = turn_radii_m(pts, closed=line.closed)
    period = line.length_m
    # The vertices strictly between the ends: where an arc meets a straight, the joining vertex's circle
    # also runs through the arc's last point, and a zone may end exactly there.
    if line.closed:
        rel = (cum - s_lo) % period
        inside = (rel > 1e-9) & (rel < s_hi - s_lo - 1e-9)
    else:
        if s_lo < 0 or s_hi > period:
            return False
        inside = (cum > s_lo + 1e-9) & (cum < s_hi - 1e-9)
    return bool(np.all(radii[inside] >= STRAIGHT_RADIUS_M))


def check_layout(track: Track, config: CueDelayConfig = CueDelayConfig(), sim: SimConfig | None = None) -> list[str]:
    """What breaks the cue-delay layout rules in `track`'s marks (empty: none). The rules:

    - every mark beyond the line sensors' reach (the sensors' offset + `tracking_envelope_m` +
      SENSOR_CLEARANCE_M), inside the camera's half-width, and near enough that the outermost pixel column
      sees it wherever the car strays within the envelope;
    - the line straight from where the car must have settled before the camera sees a mark
      (`settle_m` before) to past where the line sensors leave it (`approach_m` after), and the mark
      nearer its own line than any other;
    - every pair one cue and one probe on the same side, the probe `delay_steps` x `step_m` after its cue;
    - pairs not interleaved: the next cue enters the camera's view at least `pair_gap_m` of driving after
      the previous probe has left it;
    - the floor within the size limit.
    """
    view = _View.of(sim or SimConfig())
    problems = []
    try:
        check_floor_size(track)
    except TrackError as err:
        problems.append(str(err))
    reach = view.sensor_reach_m + config.tracking_envelope_m + SENSOR_CLEARANCE_M
    for k, m in enumerate(track.marks):
        what = f"marks[{k}] ({m.role} of pair {m.pair})"
        line = track.line(m.line)
        if m.inner_m < reach - 1e-12:
            problems.append(f"{what}: inner edge {m.inner_m * 100:.2f} cm off the line is within the line sensors' "
                            f"reach ({reach * 100:.2f} cm)")
        if m.outer_m > view.half_width_m + 1e-12:
            problems.append(f"{what}: outer edge {m.outer_m * 100:.2f} cm is past the camera's half-width "
                            f"({view.half_width_m * 100:.2f} cm)")
        if m.inner_m > view.outer_pixel_m - config.tracking_envelope_m + 1e-12:
            problems.append(f"{what}: inner edge {m.inner_m * 100:.2f} cm is too far out for the outer pixel column "
                            f"to see it when the car strays {config.tracking_envelope_m * 100:.1f} cm")
        s_lo = m.s_m - view.far_m - config.settle_m
        s_hi = m.s_m + m.length_m - view.sensor_x_m + config.approach_m
        if not _straight_between(line, s_lo, s_hi):
            problems.append(f"{what}: the line is not straight from {config.settle_m:.2f} m before the camera sees "
                            f"the mark to {config.approach_m:.2f} m past the sensors' leaving it")
        for corner in mark_corners(line.vertices_m, line.closed, m):
            index, _, _ = track.nearest(corner)
            if track.lines[index].name != m.line:
                problems.append(f"{what}: lies nearer line {track.lines[index].name!r} than its own")
                break
    pairs: dict[int, dict[str, list[Mark]]] = {}
    for m in track.marks:
        pairs.setdefault(m.pair, {}).setdefault(m.role, []).append(m)
    spans = []
    for p, roles in sorted(pairs.items()):
        if sorted((role, len(ms)) for role, ms in roles.items()) != [("cue", 1), ("probe", 1)]:
            problems.append(f"pair {p}: needs one cue and one probe, has "
                            + ", ".join(f"{len(ms)} {role}" for role, ms in sorted(roles.items())))
            continue
        cue, probe = roles["cue"][0], roles["probe"][0]
        if cue.side != probe.side:
            problems.append(f"pair {p}: probe on side {probe.side:+d}, its cue on {cue.side:+d}")
        if cue.line != probe.line or cue.delay_steps != probe.delay_steps:
            problems.append(f"pair {p}: cue and probe differ in line or delay")
            continue
        line = track.line(cue.line)
        gap = probe.s_m - cue.s_m
        if line.closed:
            gap %= line.length_m
        if abs(gap - cue.delay_steps * config.step_m) > config.step_m / 2:
            problems.append(f"pair {p}: probe {gap:.4f} m after its cue, not delay {cue.delay_steps} x "
                            f"step_m {config.step_m} = {cue.delay_steps * config.step_m:.4f} m")
        spans.append((cue.line, cue.s_m, cue.s_m + gap + probe.length_m, p))
    spacing = (view.far_m - view.near_m) + config.pair_gap_m
    for name in sorted({s[0] for s in spans}):
        line = track.line(name)
        mine = sorted(s for s in spans if s[0] == name)
        following = mine[1:] + ([(name, mine[0][1] + line.length_m, mine[0][2] + line.length_m, mine[0][3])]
                                if line.closed and len(mine) > 1 else [])
        for (_, _, end, p), (_, start, _, q) in zip(mine, following):
            if start - end < spacing - 1e-9:
                problems.append(f"pairs {p} and {q} interleave: cue {q} is {start - end:.3f} m after probe {p}'s end, "
                                f"less than the camera's footprint + pair_gap_m ({spacing:.3f} m)")
    return problems


# --- measuring a drive ------------------------------------------------------------------------------------
def pair_delays(track: Track, first_step: np.ndarray) -> dict[int, tuple[int, int]]:
    """Per pair: (nominal delay, measured delay) in control steps, the measured one the probe's first
    appearance minus its cue's (`robot.view.MarkFacts.first_step`; -1 when either was never seen)."""
    out = {}
    for p in pair_ids(track):
        cue = next(k for k, m in enumerate(track.marks) if m.pair == p and m.role == "cue")
        probe = next(k for k, m in enumerate(track.marks) if m.pair == p and m.role == "probe")
        a, b = int(first_step[cue]), int(first_step[probe])
        out[p] = (track.marks[cue].delay_steps, b - a if a >= 0 and b >= 0 else -1)
    return out
