"""`linetracer-track`: preview and check a track (a built-in name, a .json file, or `procedural --seed N`):
print a summary and write a PNG of the floor with the start pose, regions, junctions and marks (cues
orange, probes violet, each labelled pair:delay). The track may be given first without `--track`
(`linetracer-track cue_delay --seed 3 --out f.png`)."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commandline import run_command
from robot.cue import CueDelayConfig, check_layout
from robot.family import FamilyConfig, turn_radii_m
from robot.floor import write_png
from robot.marks import mark_cells, mark_frame
from robot.track import Track, TrackError, check_floor_size, rasterize
from robot.tracks import resolve_track

PROG = "linetracer-track"
# Preview raster: 1 cm cells keep a 10 m floor at 1000 px; the PNG is at most this many px a side. A track
# with marks is drawn at 5 mm (a 3 cm mark is then 6 px).
PREVIEW_RES_M = 0.01
MARKED_PREVIEW_RES_M = 0.005
MAX_PREVIEW_PX = 2000
FLOOR_RGB, LINE_RGB = (235, 235, 235), (20, 20, 20)
START_RGB, REGION_RGB, JUNCTION_RGB = (220, 30, 30), (40, 90, 220), (30, 160, 60)
MARK_RGB = {"cue": (235, 120, 0), "probe": (140, 40, 200)}
# A 3 x 5 pixel font for the marks' labels (pair:delay), one string of rows per character.
_GLYPHS = {
    "0": ("111", "101", "101", "101", "111"), "1": ("010", "110", "010", "010", "111"),
    "2": ("111", "001", "111", "100", "111"), "3": ("111", "001", "111", "001", "111"),
    "4": ("101", "101", "111", "001", "001"), "5": ("111", "100", "111", "001", "111"),
    "6": ("111", "100", "111", "101", "111"), "7": ("111", "001", "010", "010", "010"),
    "8": ("111", "101", "111", "101", "111"), "9": ("111", "101", "111", "001", "111"),
    ":": ("000", "010", "000", "010", "000"),
}
_LABEL_SCALE = 2


@dataclass(frozen=True)
class TrackCommand:
    """Preview and check a track."""

    track: str = "base"
    """Built-in track (base, variant1, variant2, variant3, junction, random, procedural) or a .json file."""
    seed: int = 0
    """Seed of the random and procedural tracks."""
    out: str = ""
    """Write a PNG of the floor here (empty: no picture)."""
    check: bool = False
    """Validate only: build and rasterize the track, print nothing but errors."""
    family: FamilyConfig = FamilyConfig()
    """The line family of the procedural track."""
    cue: CueDelayConfig = CueDelayConfig()
    """The cue-delay track's pairs, marks and loop (its layout rules are what --check checks of any marks)."""


def summary(track: Track) -> list[str]:
    """Lines describing `track`: lines, lengths, widths, dashes, tightest turn, junctions, draws."""
    x0, y0, x1, y1 = track.bounds_m(margin_m=0.0)
    out = [f"track {track.name}: {len(track.lines)} lines, {x1 - x0:.2f} x {y1 - y0:.2f} m, "
           f"start ({track.start_pose[0]:.2f}, {track.start_pose[1]:.2f}) m heading "
           f"{math.degrees(track.start_pose[2]):.0f} deg"]
    for line in track.lines:
        radius = float(turn_radii_m(line.vertices_m[:-1] if line.closed else line.points_m, closed=line.closed).min())
        dash = f"dashed {line.dash_m[0] * 100:.1f} on / {line.dash_m[1] * 100:.1f} off cm" if line.dash_m else "solid"
        out.append(f"  line {line.name}{' (main)' if line.name == track.main_line else ''}: "
                   f"{line.length_m:.2f} m {'closed' if line.closed else 'open'}, width {line.width_m * 100:.1f} cm, "
                   f"{dash}, tightest turn {radius:.2f} m")
    for j in track.junctions:
        out.append(f"  junction {j.name} ({j.kind}) at ({j.center_m[0]:.2f}, {j.center_m[1]:.2f}) m, r {j.radius_m:.2f} m")
    for r in track.regions:
        out.append(f"  region {r.name}: x {r.x_range_m}, y {r.y_range_m}")
    for k, m in enumerate(track.marks):
        out.append(f"  mark {k}: {m.role} of pair {m.pair} (delay {m.delay_steps} steps) on {m.line} at "
                   f"s {m.s_m:.3f} m, {'left' if m.side > 0 else 'right'}, {m.length_m * 100:.1f} cm long, "
                   f"{m.inner_m * 100:.1f}-{m.outer_m * 100:.1f} cm off the line")
    if track.drawn:
        out.append("  drawn: " + ", ".join(f"{k}={v}" for k, v in track.drawn.items() if k != "family"))
    return out


def _draw_box(rgb: np.ndarray, r0: int, r1: int, c0: int, c1: int, color: tuple) -> None:
    h, w, _ = rgb.shape
    r0, r1, c0, c1 = max(r0, 0), min(r1, h - 1), max(c0, 0), min(c1, w - 1)
    if r0 > r1 or c0 > c1:
        return
    rgb[r0:r1 + 1, [c0, c1]] = color
    rgb[[r0, r1], c0:c1 + 1] = color


def picture(track: Track) -> np.ndarray:
    """(H, W, 3) uint8 top-down picture of the floor, north up."""
    x0, y0, x1, y1 = track.bounds_m()
    res = max(MARKED_PREVIEW_RES_M if track.marks else PREVIEW_RES_M, max(x1 - x0, y1 - y0) / MAX_PREVIEW_PX)
    raster = rasterize(track, res_m=res)
    cells = raster.cells[::-1]  # (H, W), row 0 = north
    rgb = np.empty(cells.shape + (3,), dtype=np.uint8)
    rgb[...] = FLOOR_RGB
    rgb[cells] = LINE_RGB
    h = cells.shape[0]

    def pixel(x: float, y: float) -> tuple[float, float]:  # (row, col)
        return h - 1 - (y - raster.origin_m[1]) / res, (x - raster.origin_m[0]) / res

    for reg in track.regions:
        ra, ca = pixel(reg.x_range_m[0], reg.y_range_m[1])
        rb, cb = pixel(reg.x_range_m[1], reg.y_range_m[0])
        _draw_box(rgb, int(ra), int(rb), int(ca), int(cb), REGION_RGB)
    yy, xx = np.mgrid[0:h, 0:cells.shape[1]]
    for j in track.junctions:
        rc, cc = pixel(*j.center_m)
        ring = np.abs(np.hypot(yy - rc, xx - cc) - j.radius_m / res) < 1.0
        rgb[ring] = JUNCTION_RGB
    _draw_marks(rgb, track, raster.origin_m, res, pixel)
    x, y, yaw = track.start_pose
    r, c = pixel(x, y)
    length = 0.3 / res
    for t in np.linspace(0, 1, int(length) + 1):  # the shaft, then two barbs
        for dr, dc in ((-math.sin(yaw) * t * length, math.cos(yaw) * t * length),):
            _paint(rgb, r + dr, c + dc, START_RGB)
    for barb in (yaw + 2.6, yaw - 2.6):
        for t in np.linspace(0, 1, int(length / 3) + 1):
            tip_r, tip_c = r - math.sin(yaw) * length, c + math.cos(yaw) * length
            _paint(rgb, tip_r - math.sin(barb) * t * length / 3, tip_c + math.cos(barb) * t * length / 3, START_RGB)
    return rgb


def _draw_marks(rgb: np.ndarray, track: Track, origin_m: tuple[float, float], res: float, pixel) -> None:
    """Each mark in its role's colour and ringed; each pair joined cue to probe and labelled pair:delay
    beside its cue, on its side of the line."""
    h, w, _ = rgb.shape
    yy, xx = np.mgrid[0:h, 0:w]
    centres = {}
    for m in track.marks:
        line = track.line(m.line)
        color = MARK_RGB[m.role]
        found = mark_cells(line.vertices_m, line.closed, m, origin_m, res, (h, w))
        if found is not None:
            rows, cols, inside = found
            rgb[::-1][rows, cols][inside] = color  # (a view) the picture's row 0 is north, the raster's south
        middle, _, normal = mark_frame(line.vertices_m, line.closed, m)
        rc, cc = pixel(*(middle + normal * (m.inner_m + m.outer_m) / 2))
        rgb[np.abs(np.hypot(yy - rc, xx - cc) - max(0.04 / res, 5.0)) < 0.8] = color
        centres[(m.pair, m.role)] = (rc, cc)
        if m.role == "cue":
            lr, lc = pixel(*(middle + normal * (m.outer_m + 0.12)))
            _text(rgb, f"{m.pair}:{m.delay_steps}", int(round(lr)), int(round(lc)), color)
    for (pair, role), (r0, c0) in centres.items():
        if role == "cue" and (pair, "probe") in centres:
            r1, c1 = centres[(pair, "probe")]
            for t in np.linspace(0, 1, int(math.hypot(r1 - r0, c1 - c0)) + 1):
                rgb[int(round(r0 + t * (r1 - r0))), int(round(c0 + t * (c1 - c0)))] = MARK_RGB["probe"]


def _text(rgb: np.ndarray, text: str, r: int, c: int, color: tuple) -> None:
    """`text` in the 3 x 5 font at `_LABEL_SCALE`, centred on pixel (r, c), clipped to the picture."""
    s = _LABEL_SCALE
    height, width = 5 * s, (4 * len(text) - 1) * s
    top, left = r - height // 2, c - width // 2
    h, w, _ = rgb.shape
    for k, ch in enumerate(text):
        for gr, row in enumerate(_GLYPHS[ch]):
            for gc, bit in enumerate(row):
                if bit == "1":
                    r0, c0 = top + gr * s, left + (4 * k + gc) * s
                    rgb[max(r0, 0):min(r0 + s, h), max(c0, 0):min(c0 + s, w)] = color


def _paint(rgb: np.ndarray, r: float, c: float, color: tuple) -> None:
    h, w, _ = rgb.shape
    ri, ci = int(round(r)), int(round(c))
    rgb[max(ri - 1, 0):min(ri + 2, h), max(ci - 1, 0):min(ci + 2, w)] = color


def run(cfg: TrackCommand) -> list[str]:
    """Build (and check) the track, write the picture if asked; returns the summary lines."""
    if cfg.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {cfg.seed}")
    track = resolve_track(cfg.track, seed=cfg.seed, family=cfg.family, cue=cfg.cue)
    check_floor_size(track)
    if cfg.check:
        rasterize(track)
        problems = check_layout(track, cfg.cue) if track.marks else []
        if problems:
            more = f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
            raise TrackError(f"track {track.name!r}: {len(problems)} layout problems: " + "; ".join(problems[:3]) + more)
        return []
    lines = summary(track)
    if cfg.out:
        rgb = picture(track)
        write_png(Path(cfg.out), rgb)
        lines.append(f"wrote {cfg.out} ({rgb.shape[1]} x {rgb.shape[0]} px)")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and not args[0].startswith("-"):
        args = ["--track", *args]  # the track first, unflagged, as the README writes it
    return run_command(PROG, TrackCommand, args, _print_run)


def _print_run(cfg: TrackCommand) -> None:
    for line in run(cfg):
        print(line)


if __name__ == "__main__":
    raise SystemExit(main())
