"""The built-in track families: `base`, its three variants, `junction` and procedural `random`.

The base closed track is a stadium about 3.8 m across that passes (0, 0.5), driven counter-clockwise.
`variant1..3` are identical to it except inside the region x in [-2, -0.5] m, y in [1, 1.5] m (paper,
section 4.2 / Figure 8), where the top straight bends differently. `junction` adds two passing loops
whose forks show the camera the same image while the car may take either branch (paper, section 4.1).
`random` draws a smooth closed loop from a seed, sometimes dashed. `procedural` draws a track of the
line family in `robot.family` (width, dashes, tight turns, wiggles, forks, crossings) from a seed.
`cue_delay` draws a loop of long straights with cue -> probe mark pairs beside the line (`robot.cue`).

`resolve_track` is the one reading of a user's track argument: a built-in name or a .json file.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from robot.cue import CueDelayConfig, cue_delay_track
from robot.family import FamilyConfig, procedural_track
from robot.track import DEFAULT_WIDTH_M, Junction, Line, Region, Track, TrackError, load_track_json

TRACK_NAMES = ("base", "variant1", "variant2", "variant3", "junction", "random", "procedural", "cue_delay")
# The built-in tracks drawn from a seed (the others ignore it).
SEEDED_TRACK_NAMES = ("random", "procedural", "cue_delay")
VARIANT_REGION = Region("variant_region", (-2.0, -0.5), (1.0, 1.5))

# Stadium geometry (metres): bottom straight at y=_Y_BOTTOM, top straight at y=_Y_TOP.
_X_LEFT, _X_RIGHT = -2.3, 0.7
_Y_BOTTOM, _Y_TOP = 0.5, 1.3
_RADIUS = (_Y_TOP - _Y_BOTTOM) / 2
_STEP_M = 0.01  # sampling of curved parts


def _straight(x0: float, x1: float, y: float) -> np.ndarray:
    n = max(int(abs(x1 - x0) / 0.05), 1)
    xs = np.linspace(x0, x1, n + 1)
    return np.stack([xs, np.full_like(xs, y)], axis=1)


def _arc(center: tuple[float, float], radius: float, a0: float, a1: float) -> np.ndarray:
    n = max(int(abs(a1 - a0) * radius / _STEP_M), 2)
    angles = np.linspace(a0, a1, n + 1)
    return np.stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)], axis=1)


def _top_profile(variant: str, xs: np.ndarray) -> np.ndarray:
    """y of the top straight at xs inside the variant region (zero slope at both region ends)."""
    x_lo, x_hi = VARIANT_REGION.x_range_m
    u = (x_hi - xs) / (x_hi - x_lo)  # 0 at x=-0.5 (entered first, driving west), 1 at x=-2
    bump = (1 - np.cos(2 * np.pi * u)) / 2
    if variant == "base":
        return np.full_like(xs, _Y_TOP)
    if variant == "variant1":  # outward bump
        return _Y_TOP + 0.15 * bump
    if variant == "variant2":  # deeper inward dip
        return _Y_TOP - 0.25 * bump
    if variant == "variant3":  # S-wiggle
        return _Y_TOP + 0.12 * (np.sin(2 * np.pi * u) - 0.5 * np.sin(4 * np.pi * u))
    raise TrackError(f"unknown variant {variant!r}")


def _stadium(variant: str) -> np.ndarray:
    x_lo, x_hi = VARIANT_REGION.x_range_m
    bottom = _straight(_X_LEFT, _X_RIGHT, _Y_BOTTOM)
    right = _arc((_X_RIGHT, _Y_BOTTOM + _RADIUS), _RADIUS, -math.pi / 2, math.pi / 2)
    top_a = _straight(_X_RIGHT, x_hi, _Y_TOP)
    xs = np.linspace(x_hi, x_lo, int((x_hi - x_lo) / _STEP_M) + 1)
    top_var = np.stack([xs, _top_profile(variant, xs)], axis=1)
    top_b = _straight(x_lo, _X_LEFT, _Y_TOP)
    left = _arc((_X_LEFT, _Y_BOTTOM + _RADIUS), _RADIUS, math.pi / 2, 3 * math.pi / 2)
    pts = np.vstack([bottom[:-1], right[:-1], top_a[:-1], top_var[:-1], top_b[:-1], left[:-1]])
    return pts


def stadium_track(variant: str = "base") -> Track:
    return Track(
        name=variant,
        lines=(Line("main", _stadium(variant), closed=True, width_m=DEFAULT_WIDTH_M),),
        start_pose=(-1.0, _Y_BOTTOM, 0.0),
        regions=(VARIANT_REGION,),
    )


def _passing_loop(x_fork: float, x_merge: float, y: float, offset: float, ramp: float) -> np.ndarray:
    """A branch that leaves the straight y at x_fork, runs at y+offset, and rejoins at x_merge.

    Points are ordered in the driving direction (x_fork -> x_merge, either way along x).
    """
    direction = 1.0 if x_merge > x_fork else -1.0
    length = abs(x_merge - x_fork)
    s = np.linspace(0.0, length, int(length / _STEP_M) + 1)
    ramp_in = np.clip(s / ramp, 0, 1)
    ramp_out = np.clip((length - s) / ramp, 0, 1)

    def smooth(u: np.ndarray) -> np.ndarray:
        return u * u * (3 - 2 * u)

    ys = y + offset * np.minimum(smooth(ramp_in), smooth(ramp_out))
    return np.stack([x_fork + direction * s, ys], axis=1)


def junction_track() -> Track:
    """The base stadium with two passing loops: one forks to the right of the driving direction on the
    bottom straight, one to the left on the top straight.

    The forks open at about 20 degrees, so the two branches part inside the camera's 8 cm footprint
    and the same frames are followed by either motor action.
    """
    main = _stadium("base")
    offset, ramp = -0.22, 0.9
    south = _passing_loop(-2.0, 0.5, _Y_BOTTOM, offset, ramp)  # driving east: south is right
    north = _passing_loop(0.5, -2.0, _Y_TOP, offset, ramp)  # driving west: south is left
    return Track(
        name="junction",
        lines=(Line("main", main, closed=True), Line("loop_right", south), Line("loop_left", north)),
        start_pose=(-2.25, _Y_BOTTOM, 0.0),
        regions=(VARIANT_REGION,),
        junctions=(
            Junction("fork_right", (-2.0 + 0.3, _Y_BOTTOM), 0.3, "fork"),
            Junction("merge_right", (0.5 - 0.3, _Y_BOTTOM), 0.3, "merge"),
            Junction("fork_left", (0.5 - 0.3, _Y_TOP), 0.3, "fork"),
            Junction("merge_left", (-2.0 + 0.3, _Y_TOP), 0.3, "merge"),
        ),
        main_line="main",
    )


def _min_turn_radius(pts: np.ndarray) -> float:
    d1 = (np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)) / 2
    d2 = np.roll(pts, -1, axis=0) - 2 * pts + np.roll(pts, 1, axis=0)
    curvature = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(np.linalg.norm(d1, axis=1) ** 3, 1e-12)
    return float(1.0 / max(curvature.max(), 1e-9))


def random_track(seed: int, min_radius_m: float = 0.3, dash_probability: float = 0.3) -> Track:
    """A smooth closed loop r(theta) = R0 (1 + sum_k a_k cos(k theta + phi_k)), drawn from `seed`.

    Redrawn (from the same generator) until its tightest turn is at least `min_radius_m`, so the
    controller can follow it; with probability `dash_probability` the line is dashed (6 cm on, 2 cm off),
    which makes forward motion visible in the frame.
    """
    rng = np.random.default_rng(seed)
    for _ in range(100):
        r0 = rng.uniform(0.8, 1.4)
        ks = np.arange(2, 6)
        amps = rng.uniform(-0.2, 0.2, size=len(ks)) / ks
        phases = rng.uniform(0, 2 * np.pi, size=len(ks))
        n = int(2 * np.pi * r0 * 1.3 / _STEP_M)
        theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = r0 * (1 + (amps[:, None] * np.cos(ks[:, None] * theta[None, :] + phases[:, None])).sum(axis=0))
        pts = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
        if _min_turn_radius(pts) >= min_radius_m:
            break
    else:
        raise TrackError(f"random track seed {seed}: no loop with turns wider than {min_radius_m} m")
    dash = (0.06, 0.02) if rng.uniform() < dash_probability else None
    heading = math.atan2(pts[1, 1] - pts[0, 1], pts[1, 0] - pts[0, 0])
    return Track(
        name="random",
        lines=(Line("main", pts, closed=True, dash_m=dash),),
        start_pose=(float(pts[0, 0]), float(pts[0, 1]), heading),
    )


def make_track(name: str, seed: int = 0, family: FamilyConfig | None = None, cue: CueDelayConfig | None = None) -> Track:
    """A built-in track by name (`TRACK_NAMES`); `seed` only matters for `SEEDED_TRACK_NAMES`, `family`
    (default `FamilyConfig()`) only for `procedural`, `cue` (default `CueDelayConfig()`) only for `cue_delay`."""
    if name in ("base", "variant1", "variant2", "variant3"):
        return stadium_track(name)
    if name == "junction":
        return junction_track()
    if name == "random":
        return random_track(seed)
    if name == "procedural":
        return procedural_track(seed, family or FamilyConfig())
    if name == "cue_delay":
        return cue_delay_track(seed, cue or CueDelayConfig())
    raise ValueError(f"unknown track {name!r}; valid tracks: {', '.join(TRACK_NAMES)} (or a .json file)")


def is_track_file(spec: str | os.PathLike) -> bool:
    """Whether a track argument names a .json file (rather than a built-in track)."""
    return isinstance(spec, (str, os.PathLike)) and os.fspath(spec).lower().endswith(".json")


def check_track_spec(spec: str | os.PathLike) -> str | Path:
    """A built-in track name, or the Path of a .json track file; `ValueError` listing the valid ones
    otherwise. Checks the spelling only: the file is read by `resolve_track`."""
    if isinstance(spec, str) and spec in TRACK_NAMES:
        return spec
    if is_track_file(spec):
        return Path(spec)
    raise ValueError(f"unknown track {spec!r}; valid tracks: {', '.join(TRACK_NAMES)}, or a path to a .json file")


def resolve_track(spec: str | os.PathLike, seed: int = 0, family: FamilyConfig | None = None,
                  cue: CueDelayConfig | None = None) -> Track:
    """The track a user means by `spec`: a built-in name (`make_track(spec, seed, family, cue)`) or the path
    of a .json track file (`load_track_json`). A bad name is a `ValueError`, a bad file a `TrackError`."""
    spec = check_track_spec(spec)
    if isinstance(spec, Path):
        return load_track_json(spec)
    return make_track(spec, seed, family, cue)
