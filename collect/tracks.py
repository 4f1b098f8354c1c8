"""The tracks of a collection: `.json` variants, read once when the config is made and kept in the
dataset config, and what an episode's track draws (`track_facts`, stored per episode under `meta/`).

A `.json` variant is named by its file's stem; the file's JSON object (the layout of
`robot.Track.to_dict`) is stored in the run's config under "track_files", so a dataset describes its
own tracks, the workers build them from that copy, and a file edited since makes the config differ.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from collect import keys
from robot import Track, TrackError


def variant_name(spec: str) -> str:
    """The variant a track file records as: its file name without the extension."""
    return Path(spec).stem


def read_track_file(spec: str) -> dict:
    """The JSON object of a track file, checked by building the track from it; any problem is a
    one-line `ValueError` naming the file."""
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"{spec}: track file not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{spec}: unreadable track file ({type(err).__name__}: {err})") from None
    try:
        # NaN would never compare equal to itself, and a stored config must equal its own re-read.
        data = json.loads(text, parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as err:
        raise ValueError(f"{spec}: not valid JSON ({err})") from None
    try:
        Track.from_dict(data, source=spec)  # its errors start with the file's name
    except TrackError as err:
        raise ValueError(" ".join(str(err).split())) from None
    return data


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def track_facts(track: Track) -> dict[str, float | int]:
    """What `track` draws, by `keys.TRACK_FACT_SPECS` key: the main line's width, dashes (0, 0 when
    solid) and tightest turn (as `robot.family` draws it: a passing loop's own ramps, 0.41 m or wider,
    are not counted), and the forks and crossings among its junctions."""
    main = track.line(track.main_line)
    on, off = main.dash_m if main.dash_m else (0.0, 0.0)
    kinds = [j.kind for j in track.junctions]
    return {
        keys.LINE_WIDTH: float(main.width_m),
        keys.DASH_ON: float(on),
        keys.DASH_OFF: float(off),
        keys.MIN_RADIUS: _min_radius_m(main.vertices_m, main.closed),
        keys.FORKS: kinds.count("fork"),
        keys.CROSSINGS: kinds.count("cross"),
    }


def _min_radius_m(vertices_m: np.ndarray, closed: bool) -> float:
    """Smallest circumradius of three consecutive vertices (a circle's radius wherever it is sampled,
    however unevenly; infinite along a straight). `vertices_m` (K, 2), closed lines repeat the first."""
    v = vertices_m
    keep = np.r_[True, np.linalg.norm(np.diff(v, axis=0), axis=1) > 1e-9]
    v = v[keep]
    if closed and len(v) > 2:
        v = np.vstack([v[-2:-1], v])  # the vertex before the first, so the seam counts too
    if len(v) < 3:
        return math.inf
    a, b, c = v[:-2], v[1:-1], v[2:]  # (K-2, 2) each
    ab, bc, ca = (np.linalg.norm(x, axis=1) for x in (b - a, c - b, a - c))
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])  # twice the area
    with np.errstate(divide="ignore"):
        radius = ab * bc * ca / (2 * cross)
    return float(radius.min())
