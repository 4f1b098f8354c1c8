"""Tracks: lines on the floor as polylines with a width, named regions, junctions and marks.

A track is pure geometry (numpy only). The simulator paints it into a floor texture, the camera and the
line sensors read the same geometry through a boolean raster (`TrackRaster`), and the env uses
`Track.nearest` for progress and cross-track error.

Coordinates are world metres on the floor plane (x east, y north), yaw in radians from +x.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot.marks import NO_MARK, Mark, mark_cells

DEFAULT_WIDTH_M = 0.025
# Raster cell size: a tenth of the line width keeps the painted edge within 1 mm of the exact one.
DEFAULT_RASTER_RES_M = 0.002
# Margin of floor around the lines, so the camera never looks past the painted area near the track.
ARENA_MARGIN_M = 0.6
# The largest floor a track may span (lines plus margin), checked before the raster is allocated: 200 m
# a side is far past any room, and 2e8 cells (200 MB of booleans, 28 x 28 m at 2 mm) keeps a raster
# and its floor texture within a laptop's memory.
MAX_FLOOR_SIDE_M = 200.0
MAX_RASTER_CELLS = 200_000_000


class TrackError(ValueError):
    """A track definition that cannot be used (bad file, contradictory widths, too few points, NaN)."""


@dataclass(frozen=True, eq=False)
class Line:
    """One polyline painted on the floor.

    `points_m` is (K, 2); a closed line joins the last point back to the first. `dash_m`, when set, is
    (on_length, off_length): only the "on" parts are painted (the geometry for progress stays whole).
    """

    name: str
    points_m: np.ndarray
    closed: bool = False
    width_m: float = DEFAULT_WIDTH_M
    dash_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_m, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise TrackError(f"line {self.name!r}: points must be (K, 2), got shape {pts.shape}")
        if len(pts) < 2:
            raise TrackError(f"line {self.name!r}: needs at least 2 points, got {len(pts)}")
        if not np.all(np.isfinite(pts)):
            raise TrackError(f"line {self.name!r}: points contain NaN or infinity")
        if not (math.isfinite(self.width_m) and 0.002 <= self.width_m <= 0.5):
            raise TrackError(f"line {self.name!r}: width_m must be in [0.002, 0.5] m, got {self.width_m}")
        if self.dash_m is not None:
            on, off = self.dash_m
            if not (on > 0 and off >= 0):
                raise TrackError(f"line {self.name!r}: dash_m must be (on > 0, off >= 0), got {self.dash_m}")
        pts.setflags(write=False)
        object.__setattr__(self, "points_m", pts)

    @property
    def vertices_m(self) -> np.ndarray:
        """Polyline vertices with the first point repeated at the end for a closed line. (K', 2)"""
        if self.closed and not np.allclose(self.points_m[0], self.points_m[-1]):
            return np.vstack([self.points_m, self.points_m[:1]])
        return self.points_m

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.vertices_m, axis=0), axis=1).sum())


@dataclass(frozen=True)
class Region:
    """An axis-aligned named box on the floor (e.g. the area where the variants differ)."""

    name: str
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]

    def contains(self, xy_m: np.ndarray) -> bool:
        x, y = float(xy_m[0]), float(xy_m[1])
        return self.x_range_m[0] <= x <= self.x_range_m[1] and self.y_range_m[0] <= y <= self.y_range_m[1]


@dataclass(frozen=True)
class Junction:
    """A place where lines fork, merge or cross; the car is "at" it within `radius_m` of `center_m`."""

    name: str
    center_m: tuple[float, float]
    radius_m: float = 0.2
    kind: str = "fork"  # "fork" | "merge" | "cross"


@dataclass(frozen=True)
class TrackLocation:
    """Ground truth about a point: see `Track.locate`."""

    line: str
    s_m: float
    cross_track_m: float
    junction: str


@dataclass(frozen=True, eq=False)
class Track:
    """A named set of lines with a start pose for the car."""

    name: str
    lines: tuple[Line, ...]
    start_pose: tuple[float, float, float]  # (x_m, y_m, yaw_rad)
    regions: tuple[Region, ...] = ()
    junctions: tuple[Junction, ...] = ()
    # The line whose arc length measures a lap (progress is accumulated along the nearest line).
    main_line: str = ""
    # What a generator drew to make this track (e.g. `robot.family.procedural_track`: seed, width,
    # dashes, radius, wiggles, forks, crossings); JSON-able, empty for hand-made tracks.
    drawn: dict = field(default_factory=dict)
    # Painted patches beside the lines (`robot.marks.Mark`; the cue-delay task's cues and probes). A mark's
    # id is its index here.
    marks: tuple[Mark, ...] = ()
    _segments: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.lines:
            raise TrackError(f"track {self.name!r}: has no lines")
        names = [ln.name for ln in self.lines]
        if len(set(names)) != len(names):
            raise TrackError(f"track {self.name!r}: line names repeat: {names}")
        if not self.main_line:
            object.__setattr__(self, "main_line", names[0])
        elif self.main_line not in names:
            raise TrackError(f"track {self.name!r}: main_line {self.main_line!r} is not one of {names}")
        if not all(math.isfinite(v) for v in self.start_pose):
            raise TrackError(f"track {self.name!r}: start_pose contains NaN")
        object.__setattr__(self, "marks", tuple(self.marks))
        for k, mark in enumerate(self.marks):
            if not isinstance(mark, Mark):
                raise TrackError(f"track {self.name!r}: marks[{k}] is not a Mark")
            if mark.line not in names:
                raise TrackError(f"track {self.name!r}: marks[{k}] lies on line {mark.line!r}, not one of {names}")
            line = self.lines[names.index(mark.line)]
            if not line.closed and mark.s_m + mark.length_m > line.length_m:
                raise TrackError(f"track {self.name!r}: marks[{k}] runs past the end of line {mark.line!r} "
                                 f"(s_m {mark.s_m:.3f} + length_m {mark.length_m} > {line.length_m:.3f} m)")
            if line.closed and mark.s_m >= line.length_m:
                raise TrackError(f"track {self.name!r}: marks[{k}] s_m {mark.s_m:.3f} is not below the length of "
                                 f"closed line {mark.line!r} ({line.length_m:.3f} m)")
            if mark.inner_m <= line.width_m / 2:
                raise TrackError(f"track {self.name!r}: marks[{k}] inner_m {mark.inner_m} touches its line "
                                 f"(half width {line.width_m / 2:g} m)")
        seg_a, seg_b, seg_line, seg_s0 = [], [], [], []
        for index, line in enumerate(self.lines):
            v = line.vertices_m
            lengths = np.linalg.norm(np.diff(v, axis=0), axis=1)  # (K'-1,)
            keep = lengths > 1e-12
            s0 = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])[keep]
            seg_a.append(v[:-1][keep])
            seg_b.append(v[1:][keep])
            seg_line.append(np.full(int(keep.sum()), index))
            seg_s0.append(s0)
        main_index = names.index(self.main_line)
        object.__setattr__(self, "_main_index", main_index)
        first = sum(len(a) for a in seg_a[:main_index])
        self._segments.update(
            a=np.concatenate(seg_a), b=np.concatenate(seg_b),
            line=np.concatenate(seg_line), s0=np.concatenate(seg_s0),
            main=(first, first + len(seg_a[main_index])),
        )

    @property
    def width_m(self) -> float:
        return max(line.width_m for line in self.lines)

    def line_names(self) -> tuple[str, ...]:
        return tuple(line.name for line in self.lines)

    def line(self, name: str) -> Line:
        for ln in self.lines:
            if ln.name == name:
                return ln
        raise KeyError(f"track {self.name!r} has no line {name!r} (lines: {self.line_names()})")

    def bounds_m(self, margin_m: float = ARENA_MARGIN_M) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of all lines plus a margin."""
        pts = np.vstack([ln.points_m for ln in self.lines])
        lo = pts.min(axis=0) - margin_m
        hi = pts.max(axis=0) + margin_m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def nearest(self, xy_m: np.ndarray) -> tuple[int, float, float]:
        """Nearest point on any line to `xy_m`: (line index, arc length s_m along it, signed distance).

        The signed distance is positive when the point lies to the left of the line's direction.
        """
        seg = self._segments
        a, b = seg["a"], seg["b"]  # (S, 2)
        d = b - a  # (S, 2)
        rel = np.asarray(xy_m, dtype=np.float64)[:2] - a  # (S, 2)
        seg_len2 = np.einsum("ij,ij->i", d, d)
        u = np.clip(np.einsum("ij,ij->i", rel, d) / seg_len2, 0.0, 1.0)  # (S,)
        diff = rel - u[:, None] * d
        dist2 = np.einsum("ij,ij->i", diff, diff)
        i = int(np.argmin(dist2))
        main = seg["main"]
        if seg["line"][i] != self._main_index:
            # Where a branch still overlaps the main line (closer than half a line width), the car
            # counts as on the main line: it has not visibly left it yet.
            j = main[0] + int(np.argmin(dist2[main[0] : main[1]]))
            if math.sqrt(dist2[j]) <= math.sqrt(dist2[i]) + self.lines[self._main_index].width_m / 2:
                i = j
        cross = d[i, 0] * rel[i, 1] - d[i, 1] * rel[i, 0]
        sign = 1.0 if cross >= 0 else -1.0
        s = float(seg["s0"][i] + u[i] * math.sqrt(seg_len2[i]))
        return int(seg["line"][i]), s, sign * math.sqrt(float(dist2[i]))

    def locate(self, xy_m: np.ndarray) -> TrackLocation:
        """Where a floor point is relative to the track: nearest line, arc length, signed cross-track
        distance (positive = left of the line's direction) and the junction it is at ("" if none)."""
        index, s, signed = self.nearest(xy_m)
        return TrackLocation(self.lines[index].name, s, signed, self.junction_at(xy_m))

    def junction_at(self, xy_m: np.ndarray) -> str:
        """Name of the junction whose radius contains `xy_m`, or "" when none does."""
        x, y = float(xy_m[0]), float(xy_m[1])
        for j in self.junctions:
            if (x - j.center_m[0]) ** 2 + (y - j.center_m[1]) ** 2 <= j.radius_m**2:
                return j.name
        return ""

    # --- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "start_pose": list(self.start_pose),
            "main_line": self.main_line,
            "lines": [
                {
                    "name": ln.name, "points": ln.points_m.tolist(), "closed": ln.closed,
                    "width_m": ln.width_m, **({"dash_m": list(ln.dash_m)} if ln.dash_m else {}),
                }
                for ln in self.lines
            ],
            "regions": [
                {"name": r.name, "x_range_m": list(r.x_range_m), "y_range_m": list(r.y_range_m)}
                for r in self.regions
            ],
            "junctions": [
                {"name": j.name, "center_m": list(j.center_m), "radius_m": j.radius_m, "kind": j.kind}
                for j in self.junctions
            ],
            **({"marks": [m.to_dict() for m in self.marks]} if self.marks else {}),
            **({"drawn": dict(self.drawn)} if self.drawn else {}),
        }

    @staticmethod
    def from_dict(data: dict, source: str = "track") -> Track:
        """Build a track from the JSON layout of `to_dict`; any problem is a one-line `TrackError`."""
        if not isinstance(data, dict):
            raise TrackError(f"{source}: top level must be a JSON object, got {type(data).__name__}")
        try:
            raw_lines = data["lines"]
            if not isinstance(raw_lines, list) or not raw_lines:
                raise TrackError(f"{source}: 'lines' must be a non-empty list")
            default_width = float(data.get("width_m", DEFAULT_WIDTH_M))
            lines = []
            for k, raw in enumerate(raw_lines):
                if not isinstance(raw, dict) or "points" not in raw:
                    raise TrackError(f"{source}: lines[{k}] must be an object with 'points'")
                width = float(raw.get("width_m", default_width))
                if "width_m" in data and "width_m" in raw and width != default_width:
                    raise TrackError(
                        f"{source}: lines[{k}] width_m {width} contradicts the track width_m {default_width}"
                    )
                pts = np.asarray(raw["points"], dtype=np.float64)
                dash = raw.get("dash_m")
                lines.append(Line(
                    name=str(raw.get("name", f"line{k}")), points_m=pts, closed=bool(raw.get("closed", False)),
                    width_m=width, dash_m=tuple(float(v) for v in dash) if dash else None,
                ))
            first = lines[0].vertices_m
            heading = math.atan2(first[1, 1] - first[0, 1], first[1, 0] - first[0, 0])
            start = data.get("start_pose", [first[0, 0], first[0, 1], heading])
            regions = tuple(
                Region(r["name"], tuple(r["x_range_m"]), tuple(r["y_range_m"])) for r in data.get("regions", [])
            )
            junctions = tuple(
                Junction(j["name"], tuple(j["center_m"]), float(j.get("radius_m", 0.2)), j.get("kind", "fork"))
                for j in data.get("junctions", [])
            )
            raw_marks = data.get("marks", [])
            if not isinstance(raw_marks, list) or not all(isinstance(m, dict) for m in raw_marks):
                raise TrackError(f"{source}: 'marks' must be a list of objects")
            marks = tuple(Mark.from_dict(m) for m in raw_marks)
            drawn = data.get("drawn", {})
            if not isinstance(drawn, dict):
                raise TrackError(f"{source}: 'drawn' must be a JSON object, got {type(drawn).__name__}")
            return Track(
                name=str(data.get("name", source)), lines=tuple(lines),
                start_pose=tuple(float(v) for v in start), regions=regions, junctions=junctions,
                main_line=str(data.get("main_line", "")), drawn=dict(drawn), marks=marks,
            )
        except TrackError as err:
            raise TrackError(f"{source}: {err}" if not str(err).startswith(source) else str(err)) from None
        except (KeyError, TypeError, ValueError) as err:
            raise TrackError(f"{source}: malformed track ({type(err).__name__}: {err})") from None


def load_track_json(path: str | Path) -> Track:
    """Load a user track from a JSON file of polylines (see `Track.to_dict` for the layout)."""
    path = Path(path)
    if not path.is_file():
        raise TrackError(f"{path}: track file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise TrackError(f"{path}: not valid JSON ({err})") from None
    return Track.from_dict(data, source=str(path))


@dataclass(frozen=True, eq=False)
class TrackRaster:
    """The painted floor as a boolean grid: `cells[iy, ix]` is True where the floor is line.

    Cell (iy, ix) covers x in [x0 + ix*res, x0 + (ix+1)*res), y likewise; a floor point is looked up by
    flooring. The same grid is written into the floor texture, so what the camera computes and what
    PyBullet renders come from one source.
    """

    cells: np.ndarray  # (NY, NX) bool
    origin_m: tuple[float, float]
    res_m: float

    def lookup(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Boolean "on the line" for arrays of floor points; points off the raster read as floor."""
        ix = np.floor((x_m - self.origin_m[0]) / self.res_m).astype(np.intp)
        iy = np.floor((y_m - self.origin_m[1]) / self.res_m).astype(np.intp)
        ny, nx = self.cells.shape
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.zeros(np.shape(x_m), dtype=bool)
        out[inside] = self.cells[iy[inside], ix[inside]]
        return out

    @property
    def size_m(self) -> tuple[float, float]:
        return self.cells.shape[1] * self.res_m, self.cells.shape[0] * self.res_m


def _dash_mask(line: Line, s_m: np.ndarray) -> np.ndarray:
    """Which arc lengths `s_m` along a dashed line (`line.dash_m` set) fall in an "on" part."""
    on, off = line.dash_m
    return np.mod(s_m, on + off) < on


def check_floor_size(track: Track, res_m: float = DEFAULT_RASTER_RES_M,
                     margin_m: float = ARENA_MARGIN_M) -> tuple[int, int]:
    """(NX, NY) cells of `track`'s raster; a `TrackError` naming the size when the floor is too large
    to allocate (more than `MAX_FLOOR_SIDE_M` a side or `MAX_RASTER_CELLS` cells)."""
    x_min, y_min, x_max, y_max = track.bounds_m(margin_m)
    width_m, height_m = x_max - x_min, y_max - y_min
    if not (width_m <= MAX_FLOOR_SIDE_M and height_m <= MAX_FLOOR_SIDE_M):
        raise TrackError(f"track {track.name!r}: floor of {width_m:.4g} x {height_m:.4g} m exceeds the limit of "
                         f"{MAX_FLOOR_SIDE_M:g} m a side")
    nx = int(math.ceil(width_m / res_m))
    ny = int(math.ceil(height_m / res_m))
    if nx * ny > MAX_RASTER_CELLS:
        raise TrackError(f"track {track.name!r}: floor of {width_m:.4g} x {height_m:.4g} m is {nx * ny:,} cells at "
                         f"{res_m * 1000:g} mm, more than the limit of {MAX_RASTER_CELLS:,}")
    return nx, ny


def rasterize(track: Track, res_m: float = DEFAULT_RASTER_RES_M, margin_m: float = ARENA_MARGIN_M) -> TrackRaster:
    """Paint every line of `track` into a boolean grid: a cell is line when its centre lies within
    width/2 of the polyline (and, for dashed lines, in an "on" part); then its marks, line-coloured (a
    cell whose centre lies in the mark's rectangle). A mark that covers a line cell is a `TrackError`."""
    nx, ny = check_floor_size(track, res_m, margin_m)
    x_min, y_min, _, _ = track.bounds_m(margin_m)
    cells = _paint_lines(track, (x_min, y_min), res_m, (ny, nx))
    marks = list(_mark_cells(track, (x_min, y_min), res_m, (ny, nx)))
    for k, rows, cols, inside in marks:  # against the lines alone, before any mark is painted
        if (cells[rows, cols] & inside).any():
            raise TrackError(f"track {track.name!r}: marks[{k}] ({track.marks[k].role} of pair "
                             f"{track.marks[k].pair}) covers a line")
    for _, rows, cols, inside in marks:
        cells[rows, cols] |= inside
    return TrackRaster(cells=cells, origin_m=(x_min, y_min), res_m=res_m)


def rasterize_mark_ids(track: Track, res_m: float = DEFAULT_RASTER_RES_M, margin_m: float = ARENA_MARGIN_M) -> np.ndarray:
    """(NY, NX) int16: which mark (its index in `track.marks`) each cell of `rasterize(track, res_m, margin_m)`
    belongs to, `NO_MARK` (-1) where none. Marks that share a cell are a `TrackError`."""
    nx, ny = check_floor_size(track, res_m, margin_m)
    if len(track.marks) > np.iinfo(np.int16).max:
        raise TrackError(f"track {track.name!r}: {len(track.marks)} marks, more than an int16 id holds")
    x_min, y_min, _, _ = track.bounds_m(margin_m)
    ids = np.full((ny, nx), NO_MARK, dtype=np.int16)
    for k, rows, cols, inside in _mark_cells(track, (x_min, y_min), res_m, (ny, nx)):
        block = ids[rows, cols]
        clash = block[inside & (block != NO_MARK)]
        if clash.size:
            raise TrackError(f"track {track.name!r}: marks[{k}] and marks[{int(clash[0])}] overlap")
        block[inside] = k
    return ids


def _mark_cells(track: Track, origin_m: tuple[float, float], res_m: float, shape: tuple[int, int]):
    """(mark index, rows, cols, inside) for every mark of `track` on the grid (see `robot.marks.mark_cells`)."""
    for k, mark in enumerate(track.marks):
        line = track.line(mark.line)
        found = mark_cells(line.vertices_m, line.closed, mark, origin_m, res_m, shape)
        if found is not None:
            yield (k, *found)


def _paint_lines(track: Track, origin_m: tuple[float, float], res_m: float, shape: tuple[int, int]) -> np.ndarray:
    """(NY, NX) bool: the cells of the grid whose centres lie on a line of `track`."""
    x_min, y_min = origin_m
    ny, nx = shape
    cells = np.zeros((ny, nx), dtype=bool)
    for line in track.lines:
        half = line.width_m / 2
        v = line.vertices_m
        s_start = 0.0
        for a, b in zip(v[:-1], v[1:]):
            d = b - a
            seg_len = float(np.hypot(*d))
            if seg_len < 1e-12:
                continue
            ax, ay, dx, dy = float(a[0]), float(a[1]), float(d[0]), float(d[1])
            lo = np.minimum(a, b) - half
            hi = np.maximum(a, b) + half
            ix0 = max(int(math.floor((lo[0] - x_min) / res_m)), 0)
            ix1 = min(int(math.ceil((hi[0] - x_min) / res_m)), nx)
            iy0 = max(int(math.floor((lo[1] - y_min) / res_m)), 0)
            iy1 = min(int(math.ceil((hi[1] - y_min) / res_m)), ny)
            # Cell centres relative to a: a row (1, w) and a column (h, 1) that broadcast to (h, w).
            # Every (h, w) value is the same float64 expression per cell as with full grids.
            px = (x_min + (np.arange(ix0, ix1) + 0.5) * res_m - ax)[None, :]
            py = (y_min + (np.arange(iy0, iy1) + 0.5) * res_m - ay)[:, None]
            u = px * dx + py * dy
            u /= seg_len * seg_len
            np.minimum(u, 1.0, out=u)
            np.maximum(u, 0.0, out=u)
            ex, ey = px - u * dx, py - u * dy
            ex *= ex
            ey *= ey
            ex += ey
            on = ex <= half * half
            if line.dash_m is not None:
                on &= _dash_mask(line, s_start + u * seg_len)
            cells[iy0:iy1, ix0:ix1] |= on
            s_start += seg_len
    return cells
