"""Small images: grey levels for frames and predictions, the hit/miss overlay, and batched image logging.

An 8x12 frame drawn on a screen is magnified ~50x; Rerun's default linear filter turns it into mush,
so every image is logged with `magnification_filter="Nearest"` (an Image component in Rerun 0.41),
which keeps the pixels square without enlarging the data.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

# Frames are drawn from FLOOR_GREY (no line, probability 0) to LINE_GREY (line, 1), not black to white: the
# viewer's panels are near-black in its dark theme and white in its light one, and a frame's floor or line
# pixels at its edge would otherwise melt into the panel around it.
FLOOR_GREY = 40
LINE_GREY = 215
# Okabe-Ito colours, distinguishable with the common colour-vision deficiencies; a hit is drawn like
# a line pixel in the camera frame (near-white), a correct negative like the floor (dark grey).
COLOR_HIT = (LINE_GREY,) * 3
COLOR_MISS = (230, 159, 0)  # orange: line in the frame, not predicted
COLOR_FALSE_ALARM = (86, 180, 233)  # sky blue: predicted, not in the frame
COLOR_CORRECT_NEGATIVE = (FLOOR_GREY,) * 3
DIFF_LEGEND = (
    "white: hit (line, predicted) | orange: miss (line, not predicted) | "
    "blue: false alarm (predicted, no line) | dark grey: floor, not predicted"
)


def diff_overlay(actual: np.ndarray, predicted: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """Colour each pixel by how the prediction matches the frame. (..., H, W) -> (..., H, W, 3) uint8.

    `actual` holds {0, 1}; `predicted` holds probabilities or {0, 1}, and counts as "line" where it is
    at least `threshold`. Leading axes (time) pass through.
    """
    actual = np.asarray(actual)
    predicted = np.asarray(predicted)
    if actual.shape != predicted.shape:
        raise ValueError(f"diff_overlay: actual {actual.shape} and predicted {predicted.shape} differ in shape")
    line = actual > 0.5
    guess = predicted >= threshold
    # Index 2*line + guess: 0 correct negative, 1 false alarm, 2 miss, 3 hit.
    palette = np.array([COLOR_CORRECT_NEGATIVE, COLOR_FALSE_ALARM, COLOR_MISS, COLOR_HIT], dtype=np.uint8)
    return palette[2 * line.astype(np.intp) + guess]  # (..., H, W, 3)


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """{0, 1} frames or [0, 1] probabilities (any float or integer dtype) -> uint8 grey levels FLOOR_GREY (0)
    .. LINE_GREY (1)."""
    image = np.asarray(image)
    if image.dtype == np.uint8 and image.size and image.max() > 1:
        return image  # already grey levels
    p = np.clip(image.astype(np.float32), 0.0, 1.0)
    return np.rint(FLOOR_GREY + p * (LINE_GREY - FLOOR_GREY)).astype(np.uint8)


def squeeze_channel(frames: np.ndarray, name: str, ndim: int) -> np.ndarray:
    """Accept (..., H, W) or (..., 1, H, W) one-channel images; return (..., H, W) with `ndim` axes."""
    frames = np.asarray(frames)
    if frames.ndim == ndim + 1 and frames.shape[-3] == 1:
        frames = frames[..., 0, :, :]
    if frames.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} axes (..., H, W) or a channel axis of 1, got shape {frames.shape}")
    return frames


def log_image_format(stream: rr.RecordingStream, path: str, height: int, width: int, rgb: bool) -> None:
    """Static: the format (and nearest-neighbour filter) of every image later sent to `path` by buffer."""
    stream.log(
        path,
        rr.Image.from_fields(
            format=rr.components.ImageFormat(
                width=width, height=height, color_model="RGB" if rgb else "L", channel_datatype="U8"
            ),
            magnification_filter="Nearest",
        ),
        static=True,
        strict=True,
    )


def send_images(stream: rr.RecordingStream, path: str, indexes: list[rr.TimeColumn], images: np.ndarray) -> None:
    """One image per row: (T, H, W) grey or (T, H, W, 3) RGB uint8, after `log_image_format`."""
    images = np.ascontiguousarray(images, dtype=np.uint8)
    stream.send_columns(path, indexes=indexes, columns=rr.Image.columns(buffer=images.reshape(len(images), -1)),
                        strict=True)
