"""A procedural family of tracks drawn from a seed, so a model can be trained and tested on lines of
other kinds than the built-in ones.

`procedural_track(seed, config)` draws a closed main line shaped as a rounded polygon (straight edges
joined by circular arcs, the tightest of radius `min_radius_m`), convex or, with probability
`concave_probability`, with one or two reflex corners dented into it; or with probability
`crossing_probability` a figure-eight of two such lobes whose straight strands cross at an X. Then it
may add sinusoidal wiggles on straight edges and passing loops (forks that leave the main line at
about 20 degrees on a straight and rejoin it, as the built-in `junction` track). Line width and
dashes are drawn once for the whole track. Every draw comes from `np.random.default_rng(seed)` (the
dents from a second stream of the same seed, so a convex loop's draws do not depend on them), so a
seed is a track; a shape that breaks a rule (lines closer than `CLEARANCE_M` away from the intended
junctions, a turn tighter than the drawn radius) is redrawn from the same generator.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from robot.track import Junction, Line, Track, TrackError

_STEP_M = 0.01  # sampling of every line
# Lines (other than at a fork or a crossing) stay this far apart: the camera, 12 cm wide, then never
# sees two of them side by side.
CLEARANCE_M = 0.25
# Straight run kept between two arcs, and on each side of a crossing beyond its zone.
_MIN_STRAIGHT_M = 0.1
_CROSSING_APPROACH_M = 0.35
# Passing loops as on the `junction` track, a little steeper: 20 cm aside, reached over 0.7 m (about
# 23 degrees at the fork; the ramp's own tightest turn is 0.41 m). They may run round corners, on the
# outside, and are redrawn where they would turn tighter than the drawn radius.
FORK_OFFSET_M = 0.2
FORK_RAMP_M = 0.7
# A windowed sine over n >= 1 periods turns at most 1.37 times as tight as the plain sine A (2 pi / L)^2.
_WIGGLE_CURVATURE_FACTOR = 1.5
# A concave loop's reflex corners: each one added in the middle of an edge and pulled towards the
# loop's centre, to this fraction of the edge midpoint's distance from it (1 leaves the edge straight;
# deeper dents turn the neighbouring corners so sharply that their arcs no longer fit the edges).
_DENT_DEPTH = (0.45, 0.75)
# The concave draws come from a stream of their own, so a loop that stays convex is the same track its
# seed drew before concave loops existed.
_CONCAVE_STREAM = 1
_ATTEMPTS = 200
_DENT_ATTEMPTS = 100


def _check_range(name: str, value: tuple, lo: float, hi: float) -> None:
    ok = (isinstance(value, tuple) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)
          and all(math.isfinite(v) for v in value) and lo <= value[0] <= value[1] <= hi)
    if not ok:
        raise ValueError(f"FamilyConfig.{name} must be a (lo, hi) tuple with {lo} <= lo <= hi <= {hi}, got {value!r}")


def _check_probability(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
        raise ValueError(f"FamilyConfig.{name} must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True)
class FamilyConfig:
    """The ranges `procedural_track` draws from. A range is (lo, hi), uniform; lo == hi fixes the value.
    A probability of 0 turns its feature off, 1 always on."""

    width_m: tuple[float, float] = (0.012, 0.04)
    """Line width, m. Narrower than 1 cm could slip between the camera's 1 cm pixel centres."""
    dash_probability: float = 0.3
    """Probability that the lines are dashed (else solid)."""
    dash_on_m: tuple[float, float] = (0.03, 0.1)
    """Length of a painted dash, m."""
    dash_off_m: tuple[float, float] = (0.01, 0.03)
    """Length of a gap between dashes, m (under the camera's 8 cm footprint, so a dash is always in view)."""
    min_radius_m: tuple[float, float] = (0.3, 0.5)
    """Radius of the tightest turn, m; the controller follows 0.3 m turns (tests/robot/test_family.py)."""
    loop_radius_m: tuple[float, float] = (1.2, 1.8)
    """Distance of a simple loop's corners from its centre, m (before stretching it up to 1.5 times
    along one axis); a figure-eight's lobes are circles of this radius."""
    wiggle_probability: float = 0.3
    """Probability of sinusoidal wiggles on the straight edges without a fork."""
    wiggle_amplitude_m: tuple[float, float] = (0.02, 0.06)
    """Wiggle amplitude, m; drawn no larger than keeps the wiggles' turns within the drawn radius."""
    wiggle_wavelength_m: tuple[float, float] = (0.8, 1.6)
    """Wiggle wavelength, m; drawn no shorter than the smallest amplitude allows at the drawn radius."""
    forks: tuple[int, int] = (0, 1)
    """Number of passing loops (a fork and a merge each), uniform over the integers lo..hi."""
    crossing_probability: float = 0.3
    """Probability that the main line is a figure-eight crossing itself once (else a simple loop)."""
    crossing_angle_deg: tuple[float, float] = (40.0, 90.0)
    """Angle between the two strands at the crossing, degrees."""
    concave_probability: float = 0.3
    """Probability that a simple loop is concave (a kidney, or a peanut): one or two reflex corners
    dented into it, where the line turns the other way. Never on a figure-eight."""

    def __post_init__(self) -> None:
        _check_range("width_m", self.width_m, 0.01, 0.06)
        _check_range("dash_on_m", self.dash_on_m, 0.01, 1.0)
        _check_range("dash_off_m", self.dash_off_m, 0.005, 0.05)
        _check_range("min_radius_m", self.min_radius_m, 0.25, 5.0)
        _check_range("loop_radius_m", self.loop_radius_m, 0.5, 20.0)
        _check_range("wiggle_amplitude_m", self.wiggle_amplitude_m, 0.0, 0.2)
        _check_range("wiggle_wavelength_m", self.wiggle_wavelength_m, 0.3, 5.0)
        _check_range("crossing_angle_deg", self.crossing_angle_deg, 30.0, 90.0)
        for name in ("dash_probability", "wiggle_probability", "crossing_probability", "concave_probability"):
            _check_probability(name, getattr(self, name))
        f = self.forks
        if not (isinstance(f, tuple) and len(f) == 2 and all(isinstance(v, int) for v in f) and 0 <= f[0] <= f[1] <= 4):
            raise ValueError(f"FamilyConfig.forks must be a (lo, hi) tuple of ints with 0 <= lo <= hi <= 4, got {f!r}")
        if self.wiggle_probability > 0 and self.wiggle_amplitude_m[0] > _wiggle_amplitude_cap(
                self.min_radius_m[0], self.wiggle_wavelength_m[1]):
            raise ValueError(
                f"FamilyConfig.wiggle_amplitude_m {self.wiggle_amplitude_m} with wiggle_wavelength_m "
                f"{self.wiggle_wavelength_m} turns tighter than min_radius_m {self.min_radius_m}")

    @classmethod
    def from_dict(cls, stored: dict) -> FamilyConfig:
        """The inverse of `to_dict` (JSON lists back to tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()})

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _wiggle_amplitude_cap(radius_m: float, wavelength_m: float) -> float:
    """The largest wiggle amplitude whose own turns are no tighter than `radius_m`."""
    return (wavelength_m / (2 * math.pi)) ** 2 / (_WIGGLE_CURVATURE_FACTOR * radius_m)


class _Reject(Exception):
    """This shape breaks a rule; draw another."""


def turn_radii_m(points_m: np.ndarray, closed: bool = True) -> np.ndarray:
    """Radius of the circle through each vertex and its two neighbours (inf on straight parts). (K,)"""
    p = np.asarray(points_m, dtype=np.float64)
    prev, nxt = (np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)) if closed else (p[:-2], p[2:])
    mid = p if closed else p[1:-1]
    a, b, c = mid - prev, nxt - mid, nxt - prev
    cross = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (a, b, c))
    with np.errstate(divide="ignore"):
        r = np.where(cross > 1e-15, la * lb * lc / (2 * np.maximum(cross, 1e-300)), np.inf)
    return r if closed else np.concatenate([[np.inf], r, [np.inf]])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _rounded_polygon(corners: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]], list[float]]:
    """A closed polyline of straight edges between `corners` joined by arcs of `radii`, sampled every
    1 cm. Returns the points (K, 2), per edge i (corner i -> i+1) the point indices (start, end) of its
    straight part, and per corner its signed turn (rad, + = left)."""
    n = len(corners)
    e = [_unit(corners[(i + 1) % n] - corners[i]) for i in range(n)]  # edge i direction
    edge_len = [float(np.linalg.norm(corners[(i + 1) % n] - corners[i])) for i in range(n)]
    turns, tangents = [], []
    for i in range(n):
        e_in, e_out = e[i - 1], e[i]
        turn = math.atan2(e_in[0] * e_out[1] - e_in[1] * e_out[0], float(e_in @ e_out))
        turns.append(turn)
        tangents.append(radii[i] * math.tan(abs(turn) / 2))
    for i in range(n):
        if tangents[i] + tangents[(i + 1) % n] + _MIN_STRAIGHT_M > edge_len[i]:
            raise _Reject("corner arcs do not fit the edge")
    pieces, straights, count = [], [], 0
    for i in range(n):
        # The arc at corner i, then the straight part of edge i.
        e_in, turn, r = e[i - 1], turns[i], radii[i]
        t_in = corners[i] - tangents[i] * e_in
        if abs(turn) > 1e-9:
            side = 1.0 if turn > 0 else -1.0
            normal = side * np.array([-e_in[1], e_in[0]])
            centre = t_in + r * normal
            a0 = math.atan2(t_in[1] - centre[1], t_in[0] - centre[0])
            k = max(int(math.ceil(abs(turn) * r / _STEP_M)), 2)
            angles = a0 + turn * np.arange(k) / k
            pieces.append(centre + r * np.stack([np.cos(angles), np.sin(angles)], axis=1))
            count += k
        start = corners[i] + tangents[i] * e[i]
        end = corners[(i + 1) % n] - tangents[(i + 1) % n] * e[i]
        length = float(np.linalg.norm(end - start))
        k = max(int(math.ceil(length / _STEP_M)), 1)
        pieces.append(start + np.outer(np.arange(k) / k * length, e[i]))
        straights.append((count, count + k))
        count += k
    return np.vstack(pieces), straights, turns


def _corner_radii(rng: np.random.Generator, corners: np.ndarray, radius_m: float) -> np.ndarray:
    """The sharpest corner gets the drawn radius, the others up to 2.5 times it, as the edges allow."""
    n = len(corners)
    e = [_unit(corners[(i + 1) % n] - corners[i]) for i in range(n)]
    turns = np.array([abs(math.atan2(e[i - 1][0] * e[i][1] - e[i - 1][1] * e[i][0], float(e[i - 1] @ e[i])))
                      for i in range(n)])
    radii = radius_m * rng.uniform(1.0, 2.5, size=n)
    sharpest = int(np.argmax(turns))
    radii[sharpest] = radius_m
    for i in range(n):
        if i == sharpest or turns[i] < 1e-9:
            continue
        room = min(np.linalg.norm(corners[i] - corners[i - 1]), np.linalg.norm(corners[(i + 1) % n] - corners[i]))
        radii[i] = max(radius_m, min(radii[i], (room - _MIN_STRAIGHT_M) / 2 / math.tan(turns[i] / 2)))
    return radii


def _loop_corners(rng: np.random.Generator, size_m: float) -> np.ndarray:
    """4-6 corners around the origin on a stretched circle (long edges for forks), either way round."""
    n = int(rng.integers(4, 7))
    theta = 2 * np.pi * (np.arange(n) + rng.uniform(-0.15, 0.15, size=n)) / n
    r = size_m * rng.uniform(0.85, 1.0, size=n)
    stretch = rng.uniform(1.0, 1.5)
    corners = np.stack([stretch * r * np.cos(theta), r * np.sin(theta) / stretch], axis=1)
    return corners[::-1].copy() if rng.uniform() < 0.5 else corners


def _dent(rng: np.random.Generator, corners: np.ndarray, count: int) -> np.ndarray:
    """`corners` with `count` (1 or 2) reflex corners added, in the middle of an edge and, for two, of
    the edge about opposite (a kidney, a peanut), pulled towards the centre."""
    n = len(corners)
    length = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)  # (n,) edge i: corner i -> i+1
    first = int(np.argmax(length))  # the longest edge has the most room for the sharper corners
    edges = {first} if count == 1 else {first, (first + n // 2) % n}
    out = []
    for i in range(n):
        out.append(corners[i])
        if i in edges:
            out.append((corners[i] + corners[(i + 1) % n]) / 2 * rng.uniform(*_DENT_DEPTH))
    return np.array(out)


def _lobe_corners(rng: np.random.Generator, size_m: float, angle_rad: float) -> np.ndarray:
    """Corners of a lobe right of a crossing at the origin, clockwise from the ray at +angle/2 to the
    ray at -angle/2 (the strands cross there at `angle_rad`): the first and last where the rays enter a
    circle of radius `size_m` on the x axis, 2-4 more on its far side, so the lobe is convex."""
    half = angle_rad / 2
    reach = rng.uniform(0.8, 1.1)  # from the crossing to the lobe's first and last corners
    if size_m <= reach * math.sin(half) + 0.1:
        raise _Reject("lobe too small for its crossing angle")
    c = reach * math.cos(half) + math.sqrt(size_m**2 - (reach * math.sin(half)) ** 2)  # circle centre (c, 0)
    first = reach * np.array([math.cos(half), math.sin(half)])
    a0 = math.atan2(first[1], first[0] - c)  # in (pi/2, pi): upper left of the centre
    m = int(rng.integers(2, 5))
    sweep = (np.arange(1, m + 1) + rng.uniform(-0.2, 0.2, size=m)) / (m + 1)
    angles = a0 - 2 * a0 * sweep  # clockwise over the far side, down to -a0
    middle = np.stack([c + size_m * np.cos(angles), size_m * np.sin(angles)], axis=1)
    return np.vstack([first, middle, first * (1.0, -1.0)])


def _figure_eight_corners(rng: np.random.Generator, size_m: float, angle_rad: float) -> np.ndarray:
    right = _lobe_corners(rng, size_m, angle_rad)
    left = _lobe_corners(rng, size_m, angle_rad) * (-1.0, 1.0)  # mirrored: its corners run anticlockwise
    return np.vstack([right, left])


def _fork_ramp_m(radius_m: float) -> float:
    """Length of a passing loop's ramp aside: FORK_RAMP_M, longer where the drawn radius is wider than
    the ramp's own tightest turn (ramp^2 / (6 offset) for the smoothstep)."""
    return max(FORK_RAMP_M, math.sqrt(6 * FORK_OFFSET_M * radius_m * 1.05))


def _passing_loop(main: np.ndarray, lo: int, hi: int, side: float, ramp_m: float) -> np.ndarray:
    """A branch beside main[lo:hi] that leaves the main line at `lo`, runs FORK_OFFSET_M to one side
    (+1 left, -1 right of the driving direction) and rejoins it at `hi`. Points in the driving direction."""
    pts = main[np.arange(lo, hi + 1) % len(main)]  # (k, 2)
    s = np.arange(len(pts)) * _STEP_M
    u = np.minimum(np.clip(s / ramp_m, 0, 1), np.clip((s[-1] - s) / ramp_m, 0, 1))
    offset = FORK_OFFSET_M * u * u * (3 - 2 * u)  # smoothstep: no kink where it leaves and rejoins
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = side * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return pts + offset[:, None] * normal


def _choose_fork_spans(rng: np.random.Generator, main: np.ndarray, count: int, blocked: np.ndarray,
                       ramp_m: float) -> list[tuple[int, int, int]]:
    """`count` disjoint stretches main[lo:hi] (indices may wrap) for passing loops, each turning one way
    only, with the side (+1 left, -1 right) the branch takes: the outside of the turn, so its turns are
    wider than the main line's (either side on a straight). Points where `blocked` is set are avoided."""
    n = len(main)
    d1 = np.roll(main, -1, axis=0) - np.roll(main, 1, axis=0)
    d2 = np.roll(main, -1, axis=0) - 2 * main + np.roll(main, 1, axis=0)
    turn = np.sign(np.where(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) > 1e-9,
                            d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0], 0.0))  # (n,) +1 left, -1 right, 0 straight
    taken = blocked.copy()
    spans = []
    for lo in rng.permutation(np.arange(0, n, 10)):
        if len(spans) == count:
            break
        length = int(rng.uniform(2 * ramp_m + 0.3, 2 * ramp_m + 1.3) / _STEP_M)
        idx = np.arange(lo, lo + length + 1) % n
        guard = np.arange(lo - 50, lo + length + 51) % n  # half a metre clear of other forks
        if taken[guard].any():
            continue
        signs = set(turn[idx].tolist()) - {0.0}
        ramp = int(ramp_m / _STEP_M) + 5
        # The ramps on straights: on a curve the ramp's own turn would add to the curve's.
        if len(signs) > 1 or turn[idx[:ramp]].any() or turn[idx[-ramp:]].any():
            continue
        side = -int(signs.pop()) if signs else (1 if rng.uniform() < 0.5 else -1)
        taken[guard] = True
        spans.append((int(lo), int(lo + length), side))
    return spans


def _wiggle(points: np.ndarray, lo: int, hi: int, amplitude_m: float, wavelength_m: float) -> None:
    """Offset the straight points[lo:hi] sideways by whole periods of a sine, windowed so it leaves and
    rejoins the straight without a kink (in place)."""
    a, b = points[lo], points[hi - 1]
    length = float(np.linalg.norm(b - a))
    periods = int((length - _MIN_STRAIGHT_M) // wavelength_m)
    if periods < 1:
        return
    direction = _unit(b - a)
    normal = np.array([-direction[1], direction[0]])
    span = periods * wavelength_m
    u = (points[lo:hi] - a) @ direction - (length - span) / 2  # (k,) along the wiggled span
    inside = (u >= 0) & (u <= span)
    offset = amplitude_m * np.sin(2 * np.pi * u / wavelength_m) * np.sin(np.pi * u / span) ** 2
    points[lo:hi] += np.outer(np.where(inside, offset, 0.0), normal)


def _pairwise_close(a: np.ndarray, b: np.ndarray, distance_m: float) -> np.ndarray:
    """(len(a), len(b)) bool: which point pairs are closer than `distance_m`."""
    d = a[:, None, :] - b[None, :, :]
    return np.einsum("ijk,ijk->ij", d, d) < distance_m**2


def _check_clearance(main: np.ndarray, branches: list[tuple[np.ndarray, int, int]], cross_m: np.ndarray | None,
                     cross_zone_m: float, ramp_m: float) -> None:
    """Reject where lines come closer than CLEARANCE_M except at the intended forks and crossing."""
    s = np.arange(len(main)) * _STEP_M  # arc length, near enough at 1 cm sampling
    total = len(main) * _STEP_M
    close = _pairwise_close(main, main, CLEARANCE_M)
    gap = np.abs(s[:, None] - s[None, :])
    gap = np.minimum(gap, total - gap)
    # Within pi/2 of the clearance along the line, a turn no tighter than 0.25 m keeps points apart.
    close &= gap > math.pi / 2 * CLEARANCE_M
    if cross_m is not None:
        away = np.linalg.norm(main - cross_m, axis=1) > cross_zone_m
        close &= away[:, None] & away[None, :]  # the two strands meet inside the zone, by design
    if close.any():
        raise _Reject("main line comes back too close to itself")
    for k, (branch, lo, hi) in enumerate(branches):
        # Main-line points beside the branch's own straight (lo..hi) and its two corners are exempt.
        near = np.zeros(len(main), dtype=bool)
        idx = np.arange(lo - int(0.5 / _STEP_M), hi + int(0.5 / _STEP_M) + 1) % len(main)
        near[idx] = True
        if _pairwise_close(branch, main[~near], CLEARANCE_M).any():
            raise _Reject("a passing loop comes too close to the main line")
        middle = branch[int(ramp_m / _STEP_M): len(branch) - int(ramp_m / _STEP_M)]
        if len(middle) and _pairwise_close(middle, main, 0.9 * FORK_OFFSET_M).any():
            raise _Reject("a passing loop runs too close to the main line")
        for other, _, _ in branches[k + 1:]:
            if _pairwise_close(branch, other, CLEARANCE_M).any():
                raise _Reject("two passing loops come too close")


@dataclass(frozen=True)
class _Draw:
    """The per-track draws, made once before the shape attempts."""

    width_m: float
    dash_m: tuple[float, float] | None
    radius_m: float
    wiggle: tuple[float, float] | None  # (amplitude_m, wavelength_m)
    forks: int
    crossing_angle_deg: float | None


def _draw(rng: np.random.Generator, cfg: FamilyConfig) -> _Draw:
    width = float(rng.uniform(*cfg.width_m))
    dash = (float(rng.uniform(*cfg.dash_on_m)), float(rng.uniform(*cfg.dash_off_m))) \
        if rng.uniform() < cfg.dash_probability else None
    radius = float(rng.uniform(*cfg.min_radius_m))
    wiggle = None
    if rng.uniform() < cfg.wiggle_probability:
        a_lo, a_hi = cfg.wiggle_amplitude_m
        w_lo, w_hi = cfg.wiggle_wavelength_m
        # The shortest wavelength at which the smallest amplitude still turns no tighter than the radius.
        w_min = 2 * math.pi * math.sqrt(a_lo * _WIGGLE_CURVATURE_FACTOR * radius)
        wavelength = float(rng.uniform(max(w_lo, min(w_min, w_hi)), w_hi))
        amplitude = float(rng.uniform(a_lo, max(a_lo, min(a_hi, _wiggle_amplitude_cap(radius, wavelength)))))
        wiggle = (amplitude, wavelength)
    forks = int(rng.integers(cfg.forks[0], cfg.forks[1] + 1))
    angle = float(rng.uniform(*cfg.crossing_angle_deg)) if rng.uniform() < cfg.crossing_probability else None
    return _Draw(width, dash, radius, wiggle, forks, angle)


def procedural_track(seed: int, config: FamilyConfig = FamilyConfig()) -> Track:
    """A track of the family `config` drawn from `seed` (same seed, same track); `Track.drawn` holds
    what was drawn. `TrackError` if no shape of the family fits in 200 attempts."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"procedural track seed must be an int >= 0, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    d = _draw(rng, config)
    dent_rng = np.random.default_rng((int(seed), _CONCAVE_STREAM))
    dents = 0
    if d.crossing_angle_deg is None and dent_rng.uniform() < config.concave_probability:
        # Two dents (a peanut) leave no stretch that turns one way long enough for a passing loop.
        dents = int(dent_rng.integers(1, 3)) if d.forks == 0 else 1
    # A loop that takes none of its dents in _DENT_ATTEMPTS shapes is drawn with one fewer, down to none:
    # a concave_probability never makes a seed fail whose convex loops fit.
    for count in range(dents, -1, -1):
        for _ in range(_DENT_ATTEMPTS if count else _ATTEMPTS):
            try:
                return _build(rng, config, d, int(seed), dent_rng, count)
            except _Reject:
                continue
    raise TrackError(f"procedural track seed {seed}: no shape of the family fits ({_ATTEMPTS} attempts); "
                     f"widen FamilyConfig.loop_radius_m or ask for fewer forks")


def _build(rng: np.random.Generator, cfg: FamilyConfig, d: _Draw, seed: int, dent_rng: np.random.Generator,
           dents: int) -> Track:
    size = float(rng.uniform(*cfg.loop_radius_m))
    angle = math.radians(d.crossing_angle_deg) if d.crossing_angle_deg is not None else None
    corners = _loop_corners(rng, size) if angle is None else _figure_eight_corners(rng, size, angle)
    if dents:
        corners = _dent(dent_rng, corners, dents)
    radii = _corner_radii(rng, corners, d.radius_m)
    main, straights, _ = _rounded_polygon(corners, radii)
    crossing_edges: set[int] = set()
    cross_zone = 0.0
    if angle is not None:
        # The edges from the right lobe's last corner to the left lobe's first, and back, pass the origin.
        m = _lobe_split(corners)
        crossing_edges = {m - 1, len(corners) - 1}
        cross_zone = CLEARANCE_M / (2 * math.sin(angle / 2)) + 0.05
        for i in crossing_edges:
            lo, hi = straights[i]
            if min(np.linalg.norm(main[lo]), np.linalg.norm(main[hi - 1])) < cross_zone + _CROSSING_APPROACH_M:
                raise _Reject("the crossing's strands are not straight long enough")
    # Forks anywhere that turns one way only, never near the crossing; then wiggles on the other straights.
    blocked = np.linalg.norm(main, axis=1) < cross_zone + 0.5 if angle is not None else np.zeros(len(main), bool)
    ramp = _fork_ramp_m(d.radius_m)
    chosen = _choose_fork_spans(rng, main, d.forks, blocked, ramp)
    if len(chosen) < d.forks:
        raise _Reject("too few places for the forks")
    in_fork = np.zeros(len(main), dtype=bool)
    for lo, hi, _ in chosen:
        in_fork[np.arange(lo, hi + 1) % len(main)] = True
    free = sorted((i for i in range(len(straights)) if i not in crossing_edges),
                  key=lambda i: straights[i][1] - straights[i][0], reverse=True)
    if d.wiggle is not None:
        for i in free:
            if not in_fork[straights[i][0]:straights[i][1]].any():
                _wiggle(main, *straights[i], *d.wiggle)
    if turn_radii_m(main).min() < d.radius_m * (1 - 1e-6):
        raise _Reject("a wiggle turns tighter than the radius")
    branches, junctions = [], []
    for k, (lo, hi, side) in enumerate(chosen):
        branch = _passing_loop(main, lo, hi, float(side), ramp)
        if turn_radii_m(branch, closed=False).min() < d.radius_m * (1 - 1e-6):
            raise _Reject("a passing loop turns tighter than the radius")
        branches.append((branch, lo, hi))
        junctions.append(Junction(f"fork_{k}", tuple(branch[int(0.3 / _STEP_M)].tolist()), 0.3, "fork"))
        junctions.append(Junction(f"merge_{k}", tuple(branch[-1 - int(0.3 / _STEP_M)].tolist()), 0.3, "merge"))
    _check_clearance(main, branches, np.zeros(2) if angle is not None else None, cross_zone, ramp)
    if angle is not None:
        junctions.append(Junction("cross_0", (0.0, 0.0), cross_zone, "cross"))
    # Start at the beginning of the longest straight that is not a crossing's strand.
    lo, hi = straights[free[0]] if free else straights[0]
    heading = main[min(lo + 1, hi - 1)] - main[lo]
    start_pose = (float(main[lo, 0]), float(main[lo, 1]), math.atan2(heading[1], heading[0]))
    lines = [Line("main", main, closed=True, width_m=d.width_m, dash_m=d.dash_m)]
    lines += [Line(f"loop_{k}", pts, width_m=d.width_m, dash_m=d.dash_m) for k, (pts, _, _) in enumerate(branches)]
    drawn = {
        "seed": seed, "width_m": d.width_m, "dash_m": list(d.dash_m) if d.dash_m else None,
        "min_radius_m": d.radius_m, "loop_radius_m": size, "corners": len(corners),
        "wiggle_amplitude_m": d.wiggle[0] if d.wiggle else None,
        "wiggle_wavelength_m": d.wiggle[1] if d.wiggle else None,
        "forks": d.forks, "crossings": 0 if angle is None else 1, "crossing_angle_deg": d.crossing_angle_deg,
        "concave_corners": dents,
        "family": cfg.to_dict(),
    }
    return Track(name="procedural", lines=tuple(lines), start_pose=start_pose, junctions=tuple(junctions),
                 main_line="main", drawn=drawn)


def _lobe_split(corners: np.ndarray) -> int:
    """Index of the left lobe's first corner (the first corner with x < 0)."""
    return int(np.flatnonzero(corners[:, 0] < 0)[0])
