"""The visible floor: the track raster written as a texture onto a textured quad.

Files go into a directory the caller owns (the simulator's temporary directory), never into the
package folder, so several simulators in one or many processes never share a file.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from robot.track import TrackRaster

LINE_RGB = (20, 20, 20)
FLOOR_RGB = (235, 235, 235)


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG with the standard library (robot/ needs no imaging dep)."""
    h, w, _ = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), dtype=np.uint8), rgb.reshape(h, w * 3)], axis=1)  # filter byte 0

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw.tobytes(), 3))
        + chunk(b"IEND", b"")
    )


def floor_texture(raster: TrackRaster) -> np.ndarray:
    """(H, W, 3) uint8 texture; image row 0 is the raster's largest y (north up, as seen from above)."""
    cells = raster.cells[::-1]  # (NY, NX), row 0 = north edge
    rgb = np.empty(cells.shape + (3,), dtype=np.uint8)
    rgb[...] = FLOOR_RGB
    rgb[cells] = LINE_RGB
    return rgb


def write_floor(raster: TrackRaster, directory: Path) -> tuple[Path, Path]:
    """Write the floor quad (OBJ with UVs spanning the raster) and its texture; returns both paths."""
    x0, y0 = raster.origin_m
    sx, sy = raster.size_m
    x1, y1 = x0 + sx, y0 + sy
    png = directory / "floor.png"
    write_png(png, floor_texture(raster))
    obj = directory / "floor.obj"
    obj.write_text(
        f"v {x0} {y0} 0\nv {x1} {y0} 0\nv {x1} {y1} 0\nv {x0} {y1} 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
    )
    return obj, png
