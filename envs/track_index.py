"""A grid index over a track's line segments: `Track.nearest`'s answer in a few microseconds.

`Track.nearest` measures every segment of every line (~500-1000 on the built-in tracks) with numpy,
70-150 us a call here, a quarter of a control step; the env asks once or twice a step. A
`SegmentGrid` precomputes, for every 2 cm grid cell within `reach_m` of a line, the few segments that
can be the nearest one for some point of that cell, and measures only those, in plain Python (numpy's
per-call overhead is larger than the work for ~10 segments). `TrackIndex` puts `Track.nearest`'s
main-line rule on top.

Why the candidate lists are complete: with c the cell centre, h half its diagonal and d the distance
to a segment, |d(p) - d(c)| <= h for every point p of the cell. The nearest segment k* of p thus has
d_c(k*) - h <= d_p(k*) <= d_p(j) <= d_c(j) + h for all j, i.e. d_c(k*) <= min_j d_c(j) + 2h, the
filing rule. A cell lists its candidates nearest (to its centre) first with the lower bound
(d_c - h)^2 on each one's squared distance from any point of the cell; the search stops at the first
bound above the best distance found, usually after two or three segments. Ties go to the segment first
in track order, as `Track.nearest`'s argmin does. Points in cells farther than `reach_m` from every line
(the car is lost) fall back to the full search.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from robot import Track

# 2 cm cells file ~10-20 candidates a cell on the built-in tracks (2-3 of them measured per query); the
# 20 cm reach is well past where the camera loses the line (6 cm either side), so the slow fallback
# only runs for a lost car.
DEFAULT_CELL_M = 0.02
DEFAULT_REACH_M = 0.2


class SegmentGrid:
    """Nearest point on some lines of `track` (all by default): the plain nearest segment, no preferences."""

    def __init__(self, track: Track, lines: Sequence[str] | None = None,
                 cell_m: float = DEFAULT_CELL_M, reach_m: float = DEFAULT_REACH_M) -> None:
        if not (cell_m > 0 and reach_m > 0):
            raise ValueError(f"SegmentGrid cell_m and reach_m must be positive, got {cell_m}, {reach_m}")
        names = track.line_names()
        wanted = names if lines is None else tuple(lines)
        unknown = sorted(set(wanted) - set(names))
        if unknown:
            raise ValueError(f"track {track.name!r} has no lines {unknown} (lines: {names})")
        parts = []
        for index, line in enumerate(track.lines):
            if line.name not in wanted:
                continue
            v = line.vertices_m  # (K', 2)
            lengths = np.linalg.norm(np.diff(v, axis=0), axis=1)  # (K'-1,)
            keep = lengths > 1e-12  # the segments Track.nearest searches
            s0 = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])[keep]
            a, d = v[:-1][keep], (v[1:] - v[:-1])[keep]  # (S, 2) each
            parts.append(np.column_stack([a, d, np.einsum("ij,ij->i", d, d), s0, np.full(len(a), index)]))
        table = np.vstack(parts)  # (S, 7): ax, ay, dx, dy, |d|^2, s0, line index
        self._a, self._d, self._len2 = table[:, 0:2], table[:, 2:4], table[:, 4]
        self._s0, self._line = table[:, 5], table[:, 6].astype(np.intp)
        # One tuple of Python floats per segment, shared by every cell that lists it.
        self._segments = [tuple(row[:6]) + (int(row[6]), k) for k, row in enumerate(table.tolist())]
        self._inv_cell = 1.0 / cell_m
        self._cells = self._file_segments(cell_m, reach_m)

    def _file_segments(self, cell_m: float, reach_m: float) -> dict[int, tuple | None]:
        """Set up the grid; each cell's candidates are filed on its first lookup (`_file_cell`): the car
        visits a thin band of cells, and filing every cell of the track's box up front cost most of an
        env's first reset (a million cell-segment pairs on the junction track)."""
        self._half_diag = cell_m * math.sqrt(0.5)
        self._reach_m = reach_m
        self._cell_m = cell_m
        dilate = reach_m + 2 * self._half_diag
        end = self._a + self._d
        lo = np.minimum(self._a, end) - dilate  # (S, 2)
        hi = np.maximum(self._a, end) + dilate
        self._x0, self._y0 = lo.min(axis=0).tolist()
        inv = self._inv_cell
        self._i_lo = np.floor((lo - (self._x0, self._y0)) * inv).astype(np.intp)  # (S, 2)
        self._i_hi = np.floor((hi - (self._x0, self._y0)) * inv).astype(np.intp)
        self._nx = int(self._i_hi[:, 0].max()) + 1
        self._ny = int(self._i_hi[:, 1].max()) + 1
        return {}

    def _file_cell(self, ix: int, iy: int) -> tuple | None:
        """The candidates of cell (ix, iy), nearest first, with a squared lower bound on each one's distance
        from any point of the cell; None when no segment is within reach (the full search answers)."""
        # The segments whose bounding box, dilated by the reach and the cell's diagonal, covers the cell.
        covers = np.flatnonzero((self._i_lo[:, 0] <= ix) & (ix <= self._i_hi[:, 0])
                                & (self._i_lo[:, 1] <= iy) & (iy <= self._i_hi[:, 1]))  # (P,)
        if not len(covers):
            return None
        centre = np.array((self._x0 + (ix + 0.5) * self._cell_m, self._y0 + (iy + 0.5) * self._cell_m))
        rel = centre - self._a[covers]  # (P, 2)
        d = self._d[covers]
        u = np.clip(np.einsum("ij,ij->i", rel, d) / self._len2[covers], 0.0, 1.0)
        dist = np.linalg.norm(rel - u[:, None] * d, axis=1)  # (P,) centre to segment
        dmin = float(dist.min())
        if dmin > self._reach_m:
            return None
        keep = dist <= dmin + 2 * self._half_diag  # a farther one cannot be nearest anywhere in the cell
        seg, dist = covers[keep], dist[keep]
        order = np.lexsort((seg, dist))  # nearest first, ties in track order
        seg, dist = seg[order], dist[order]
        # Once a candidate's bound exceeds the best squared distance found, no later one can win.
        bound2 = (np.maximum(dist - self._half_diag - 1e-9, 0.0) ** 2).tolist()  # 1 nm below: rounding-safe
        return tuple(bound2), tuple(self._segments[k] for k in seg.tolist())

    def nearest(self, x_m: float, y_m: float) -> tuple[int, float, float]:
        """(line index in `track.lines`, arc length s_m along it, signed distance, + = left of the line)."""
        fx = (x_m - self._x0) * self._inv_cell
        fy = (y_m - self._y0) * self._inv_cell
        cell = None
        if 0.0 <= fx < self._nx and 0.0 <= fy < self._ny:
            ix, iy = int(fx), int(fy)
            key = iy * self._nx + ix
            try:
                cell = self._cells[key]
            except KeyError:
                cell = self._cells[key] = self._file_cell(ix, iy)
        if cell is None:
            return self._nearest_all(x_m, y_m)
        best, best_k = math.inf, -1
        for bound2, (ax, ay, dx, dy, len2, s0, line, k) in zip(*cell):
            if bound2 > best:
                break
            rx, ry = x_m - ax, y_m - ay
            u = (rx * dx + ry * dy) / len2
            u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
            ex, ey = rx - u * dx, ry - u * dy
            dist2 = ex * ex + ey * ey
            if dist2 < best or (dist2 == best and k < best_k):
                best, best_k, hit = dist2, k, (line, s0, u, len2, dx * ry - dy * rx)
        line, s0, u, len2, cross = hit
        dist = math.sqrt(best)
        return line, s0 + u * math.sqrt(len2), dist if cross >= 0 else -dist

    def _nearest_all(self, x_m: float, y_m: float) -> tuple[int, float, float]:
        """The full search, as `Track.nearest` does it, over this grid's segments."""
        rel = np.array((x_m, y_m)) - self._a  # (S, 2)
        u = np.clip(np.einsum("ij,ij->i", rel, self._d) / self._len2, 0.0, 1.0)  # (S,)
        diff = rel - u[:, None] * self._d
        dist2 = np.einsum("ij,ij->i", diff, diff)  # (S,)
        i = int(np.argmin(dist2))
        cross = self._d[i, 0] * rel[i, 1] - self._d[i, 1] * rel[i, 0]
        dist = math.sqrt(float(dist2[i]))
        s = float(self._s0[i] + u[i] * math.sqrt(self._len2[i]))
        return int(self._line[i]), s, dist if cross >= 0 else -dist


class TrackIndex:
    """`Track.nearest` (and so `Track.locate`) from grids, plus the nearest point on the main line.

    `Track.nearest` takes the nearest segment of any line, except that a branch still within half a
    line width of the main line's nearest point counts as the main line (the car has not visibly left
    it); this repeats that rule with one grid over all lines and one over the main line.
    """

    def __init__(self, track: Track, cell_m: float = DEFAULT_CELL_M, reach_m: float = DEFAULT_REACH_M) -> None:
        self.track = track
        self.main_index = track.line_names().index(track.main_line)
        self._all = SegmentGrid(track, None, cell_m, reach_m)
        single = len(track.lines) == 1
        self._main = self._all if single else SegmentGrid(track, (track.main_line,), cell_m, reach_m)
        self._overlap_m = track.line(track.main_line).width_m / 2
        if single:  # one line: no main-line rule to apply, one lookup a step
            self.locate = self._locate_single

    def _locate_single(self, x_m: float, y_m: float) -> tuple[int, float, float, float]:
        line, s, signed = self._all.nearest(x_m, y_m)
        return line, s, signed, s

    def locate(self, x_m: float, y_m: float) -> tuple[int, float, float, float]:
        """(line index, s_m, signed distance) as `Track.nearest` gives them, then s_m on the main line."""
        line, s, signed = self._all.nearest(x_m, y_m)
        if line == self.main_index:
            return line, s, signed, s
        main_line, main_s, main_signed = self._main.nearest(x_m, y_m)
        if abs(main_signed) <= abs(signed) + self._overlap_m:
            return main_line, main_s, main_signed, main_s
        return line, s, signed, main_s

    def nearest(self, x_m: float, y_m: float) -> tuple[int, float, float]:
        """What `Track.nearest((x_m, y_m))` returns (to rounding: the same segment, s_m within 1e-12 m)."""
        return self.locate(x_m, y_m)[:3]
