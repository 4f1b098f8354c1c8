"""Rerun timeline names and entity paths, defined once for every recording the project writes.

The dataset view, the training view and the live view share the camera, map and model paths, so one
layout reads the same in all three. Per-layer and per-unit paths come from the small functions below;
nothing else in `viz/` spells a path.

Timelines
---------
| name | kind | used by |
|---|---|---|
| `step` | sequence: control step k | dataset episodes, the live loop |
| `sim_time` | duration, seconds | dataset episodes, the live loop |
| `train_step` | sequence: optimiser step | training (losses, summaries) |
| `val_frame` | sequence: validation sequences laid end to end | training (logged sequences) |

`val_frame` is not the time within one sequence: sequence i occupies its own range of `val_frame`
(with one empty frame before the next), so scrubbing it steps through the frames of every logged sequence.
Every frame of a logged sequence also carries its `train_step`, so on the `train_step` timeline (where the
training layout opens) the images show the last frame of the latest sequence. A sequence's per-frame series
(commands, pixel error, attention, representation change) are bar charts over its frames, logged once per
sequence on both timelines: a time-series plot would draw them on `val_frame` only, and show nothing on
`train_step`.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from rerun import escape_entity_path_part

TIMELINE_STEP = "step"
TIMELINE_SIM_TIME = "sim_time"
TIMELINE_TRAIN_STEP = "train_step"
TIMELINE_VAL_FRAME = "val_frame"


def control_indexes(steps: np.ndarray, times_s: np.ndarray) -> list[rr.TimeColumn]:
    """`step` and `sim_time` index columns for `send_columns`. Seconds become integer nanoseconds by
    rounding here: Rerun 0.41 truncates a float array (4.1 s would land on 4099999999 ns)."""
    nanos = np.rint(np.asarray(times_s, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    return [rr.TimeColumn(TIMELINE_STEP, sequence=np.asarray(steps, dtype=np.int64)),
            rr.TimeColumn(TIMELINE_SIM_TIME, duration=nanos)]


# --- camera: the 8x12 frame and what the model makes of it -----------------------------------------
CAMERA = "camera"
CAMERA_FRAME = "camera/frame"
"""The camera frame i_k (Image, line pixels white)."""
CAMERA_PREDICTED = "camera/predicted"
"""The model's prediction of the frame shown beside it (Image, probability as grey level)."""
CAMERA_DIFF = "camera/diff"
"""Frame vs prediction: hits, misses, false alarms and correct negatives (RGB Image, `images.diff_overlay`)."""
CAMERA_PREDICTED_NEXT = "camera/predicted_next"
"""Live only: the prediction of the next frame i_{k+1}, made at step k (Image)."""

# --- sensors and wheels ----------------------------------------------------------------------------
WHEELS = "wheels"
LINE_SENSORS = "sensors/line"
"""Left, centre, right line sensors (Scalars, 3 series)."""
WHEEL_VELOCITY = "wheels/velocity"
"""Measured wheel velocities, rad/s, left/right (Scalars, 2 series)."""
WHEEL_COMMAND = "wheels/command"
"""Commanded wheel velocities u_k, rad/s, left/right (Scalars, 2 series)."""
LABELS = "labels"
"""Dataset labels, one Scalars entity per key below this path."""

# --- top-down map, world metres with y flipped for the 2D view (`map_view.to_view`) ----------------
MAP = "map"
MAP_TRACK = "map/track"
"""The painted lines (LineStrips2D, static)."""
MAP_DRIVEN = "map/driven"
"""Dataset only: the whole driven path of the episode (LineStrips2D, static)."""
MAP_PATH = "map/path"
"""One point per step; the blueprint shows every point up to the time cursor, so the path grows."""
MAP_CAR = "map/car"
"""The car's pose: an arrow from the axle midpoint along the heading (Arrows2D)."""
MAP_FOOTPRINT = "map/footprint"
"""Outline of the floor patch the camera sees (LineStrips2D)."""
MAP_FOOTPRINT_PIXELS = "map/footprint/pixels"
"""The camera frame's line pixels drawn on the floor, one point per pixel centre (Points2D)."""
MAP_FOOTPRINT_PREDICTED = "map/footprint/predicted"
"""Live only: the predicted next frame drawn where its pixels will land (Points2D, alpha = probability;
unlikely pixels left out)."""
MAP_SENSORS = "map/sensors"
"""Dataset only: the line sensor points, lit when they see the line (Points2D)."""

# --- model internals (MT-AFA-PredNet) --------------------------------------------------------------
MODEL = "model"
ATTENTION = "model/attention"
REPRESENTATION_CHANGE = "model/representation_change"
ERROR = "error"
ERROR_RUNNING = "error/running"
"""Live only: running mean absolute pixel error of the model and of copy-last-frame (Scalars, 2 series)."""

# --- training --------------------------------------------------------------------------------------
LOSS = "loss"
LOSS_TRAIN = "loss/train"
LOSS_VALIDATION = "loss/validation"
LAYER_ERROR = "layer_error"
"""Unweighted mean error units per layer (Eq 8), below it `train/layer{l}` and `validation/layer{l}`."""
ACTIVITY = "activity"
"""Per validation, on `train_step`: per layer `activity/temporal_std_ratio/layer{l}` (temporal std of R_l
over the held-out sequences relative to layer 1's) and `activity/constant_targets/layer{l}` (fraction of
target channels X_l that never change)."""
SUMMARY = "summary"
"""Per logged validation sequence, on `train_step`: mean attention and mean representation change."""
SUMMARY_ATTENTION = "summary/attention"
SUMMARY_CHANGE = "summary/representation_change"
VALIDATION = "validation"
VALIDATION_FRAME = "validation/frame"
VALIDATION_PREDICTED = "validation/predicted"
VALIDATION_DIFF = "validation/diff"
VALIDATION_COMMAND = "validation/command"
"""Per frame of the sequence, the wheel commands: `validation/command/left` and `/right` (BarCharts)."""
VALIDATION_FRAME_ERROR = "validation/frame_error"
"""Per frame of the sequence: mean absolute pixel error of the model (`/model`) and of copy-last-frame
(`/copy_last`) (BarCharts)."""
VALIDATION_ATTENTION = "validation/attention"
VALIDATION_CHANGE = "validation/representation_change"


def attention_path(layer: int) -> str:
    """Attention weights over the N units of `layer` (Scalars, N series)."""
    return f"{ATTENTION}/layer{layer}"


def representation_path(layer: int) -> str:
    """Every unit's representation R^d_l of `layer` (Tensor, dims unit, channel, height, width)."""
    return f"{MODEL}/layer{layer}/representation"


def generated_tensor_path(layer: int) -> str:
    """What each unit of an upper `layer` alone would generate (Tensor, dims unit, channel, height, width)."""
    return f"{MODEL}/layer{layer}/generated"


def generated_image_path(layer: int, unit: int) -> str:
    """The frame that `unit` of a one-channel (bottom) `layer` alone would generate (Image)."""
    return f"{MODEL}/layer{layer}/unit{unit}/generated"


def validation_series_path(group: str, name: str) -> str:
    """One bar series of a logged sequence: `group` one of the VALIDATION_* series paths."""
    return f"{group}/{name}"


def validation_attention_path(layer: int) -> str:
    """Per frame of a logged sequence, the attention over `layer`'s units: below it one BarChart per unit."""
    return f"{VALIDATION_ATTENTION}/layer{layer}"


def validation_change_path(layer: int) -> str:
    """Per frame of a logged sequence, the step-to-step change of `layer`'s representation (BarChart)."""
    return f"{VALIDATION_CHANGE}/layer{layer}"


def representation_change_path(layer: int) -> str:
    """Step-to-step change of `layer`'s representation (Scalars)."""
    return f"{REPRESENTATION_CHANGE}/layer{layer}"


def layer_error_path(split: str, layer: int) -> str:
    """`split` is "train" or "validation"."""
    return f"{LAYER_ERROR}/{split}/layer{layer}"


def summary_attention_path(layer: int) -> str:
    return f"{SUMMARY_ATTENTION}/layer{layer}"


def summary_change_path(layer: int) -> str:
    return f"{SUMMARY_CHANGE}/layer{layer}"


def label_path(key: str) -> str:
    # Dataset keys carry dots ("label.line"); escaping keeps any key one path part.
    return f"{LABELS}/{escape_entity_path_part(key)}"


def activity_path(kind: str, layer: int) -> str:
    """`kind`: "temporal_std_ratio" or "constant_targets"."""
    return f"{ACTIVITY}/{kind}/layer{layer}"
