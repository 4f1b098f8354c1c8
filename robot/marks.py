"""Marks: small painted patches beside a line (the cue-delay task's cues and probes, `robot.cue`).

A mark is a rectangle aligned with its line at the mark's middle: `length_m` along the line from arc
length `s_m` (the end the car reaches first, driving the way the line's points run), across from
`inner_m` to `outer_m` off the centreline on `side` (+1 left, -1 right of the direction of travel). It is
painted line-coloured into the floor raster (so the camera sees it as line) and into a second raster of
mark ids (`rasterize_mark_ids`, -1 where there is none), from which a caller reads which camera pixels
see which mark (`robot.view.FloorView`). The raster functions live in `robot.track`; this module holds
the mark and its geometry (numpy only, no project imports, so `robot.track` can import it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# What a mark is for, by index (the per-frame role a recorder stores: 0 cue, 1 probe, -1 no mark).
MARK_ROLES = ("cue", "probe")
NO_MARK = -1


@dataclass(frozen=True)
class Mark:
    """One painted patch beside line `line` (see the module docstring for the geometry)."""

    role: str  # "cue" | "probe" (MARK_ROLES)
    pair: int  # the cue and probe of one pair share it
    side: int  # +1 left, -1 right of the line's direction
    line: str
    s_m: float  # arc length of the mark's first-reached end along `line`
    length_m: float = 0.03
    inner_m: float = 0.035
    outer_m: float = 0.06
    delay_steps: int = 0  # the pair's nominal cue-to-probe delay in control steps (0: not a timed pair)

    def __post_init__(self) -> None:
        if self.role not in MARK_ROLES:
            raise ValueError(f"Mark.role must be one of {MARK_ROLES}, got {self.role!r}")
        if isinstance(self.pair, bool) or not isinstance(self.pair, (int, np.integer)) or self.pair < 0:
            raise ValueError(f"Mark.pair must be an int >= 0, got {self.pair!r}")
        if self.side not in (1, -1):
            raise ValueError(f"Mark.side must be +1 (left) or -1 (right), got {self.side!r}")
        if not (isinstance(self.s_m, (int, float, np.floating)) and math.isfinite(self.s_m) and self.s_m >= 0):
            raise ValueError(f"Mark.s_m must be a finite arc length >= 0, got {self.s_m!r}")
        if not (math.isfinite(self.length_m) and 0.005 <= self.length_m <= 0.5):
            raise ValueError(f"Mark.length_m must be in [0.005, 0.5] m, got {self.length_m!r}")
        if not (math.isfinite(self.inner_m) and math.isfinite(self.outer_m) and 0 < self.inner_m < self.outer_m <= 0.5):
            raise ValueError(f"Mark.inner_m/outer_m must satisfy 0 < inner_m < outer_m <= 0.5 m, "
                             f"got {self.inner_m!r}, {self.outer_m!r}")
        if isinstance(self.delay_steps, bool) or not isinstance(self.delay_steps, (int, np.integer)) or self.delay_steps < 0:
            raise ValueError(f"Mark.delay_steps must be an int >= 0, got {self.delay_steps!r}")
        object.__setattr__(self, "pair", int(self.pair))
        object.__setattr__(self, "side", int(self.side))
        object.__setattr__(self, "delay_steps", int(self.delay_steps))
        object.__setattr__(self, "s_m", float(self.s_m))

    @property
    def role_index(self) -> int:
        return MARK_ROLES.index(self.role)

    def flipped(self) -> Mark:
        """The same mark on the other side of its line."""
        return Mark(self.role, self.pair, -self.side, self.line, self.s_m, self.length_m, self.inner_m,
                    self.outer_m, self.delay_steps)

    def with_side(self, side: int) -> Mark:
        return self if side == self.side else self.flipped()

    def to_dict(self) -> dict:
        return {"role": self.role, "pair": self.pair, "side": self.side, "line": self.line, "s_m": self.s_m,
                "length_m": self.length_m, "inner_m": self.inner_m, "outer_m": self.outer_m,
                "delay_steps": self.delay_steps}

    @staticmethod
    def from_dict(data: dict) -> Mark:
        return Mark(role=str(data["role"]), pair=int(data["pair"]), side=int(data["side"]), line=str(data["line"]),
                    s_m=float(data["s_m"]), length_m=float(data.get("length_m", 0.03)),
                    inner_m=float(data.get("inner_m", 0.035)), outer_m=float(data.get("outer_m", 0.06)),
                    delay_steps=int(data.get("delay_steps", 0)))


def point_at(vertices_m: np.ndarray, s_m: float, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """(point (2,), unit tangent (2,)) at arc length `s_m` along a polyline's vertices (K, 2); a closed
    line's arc length wraps."""
    v = np.asarray(vertices_m, dtype=np.float64)
    seg = np.diff(v, axis=0)  # (K-1, 2)
    lengths = np.linalg.norm(seg, axis=1)
    keep = lengths > 1e-12
    v0, seg, lengths = v[:-1][keep], seg[keep], lengths[keep]
    cum = np.concatenate([[0.0], np.cumsum(lengths)])  # (S+1,)
    s = s_m % cum[-1] if closed else min(max(s_m, 0.0), cum[-1])
    i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
    t = seg[i] / lengths[i]
    return v0[i] + (s - cum[i]) * t, t


def mark_frame(vertices_m: np.ndarray, closed: bool, mark: Mark) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(middle (2,), tangent (2,), normal toward the mark's side (2,)) of `mark` on its line."""
    middle, tangent = point_at(vertices_m, mark.s_m + mark.length_m / 2, closed)
    left = np.array([-tangent[1], tangent[0]])
    return middle, tangent, mark.side * left


def mark_corners(vertices_m: np.ndarray, closed: bool, mark: Mark) -> np.ndarray:
    """(4, 2) world corners of the mark's rectangle: near-inner, far-inner, far-outer, near-outer."""
    middle, t, n = mark_frame(vertices_m, closed, mark)
    h = mark.length_m / 2
    return np.array([middle - h * t + mark.inner_m * n, middle + h * t + mark.inner_m * n,
                     middle + h * t + mark.outer_m * n, middle - h * t + mark.outer_m * n])


def mark_cells(vertices_m: np.ndarray, closed: bool, mark: Mark, origin_m: tuple[float, float], res_m: float,
               shape: tuple[int, int]) -> tuple[slice, slice, np.ndarray] | None:
    """The raster cells whose centres lie in the mark: (rows, cols, inside (h, w) bool) of the bounding box
    clipped to a grid of `shape` (NY, NX) at `origin_m` and `res_m`; None when the box is off the grid."""
    corners = mark_corners(vertices_m, closed, mark)
    middle, t, n = mark_frame(vertices_m, closed, mark)
    ny, nx = shape
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    ix0 = max(int(math.floor((lo[0] - origin_m[0]) / res_m)), 0)
    ix1 = min(int(math.ceil((hi[0] - origin_m[0]) / res_m)) + 1, nx)
    iy0 = max(int(math.floor((lo[1] - origin_m[1]) / res_m)), 0)
    iy1 = min(int(math.ceil((hi[1] - origin_m[1]) / res_m)) + 1, ny)
    if ix0 >= ix1 or iy0 >= iy1:
        return None
    px = (origin_m[0] + (np.arange(ix0, ix1) + 0.5) * res_m - middle[0])[None, :]  # (1, w)
    py = (origin_m[1] + (np.arange(iy0, iy1) + 0.5) * res_m - middle[1])[:, None]  # (h, 1)
    along = px * t[0] + py * t[1]  # (h, w)
    across = px * n[0] + py * n[1]  # (h, w), positive toward the mark's side
    inside = (np.abs(along) <= mark.length_m / 2) & (across >= mark.inner_m) & (across <= mark.outer_m)
    return slice(iy0, iy1), slice(ix0, ix1), inside
