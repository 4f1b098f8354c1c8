"""A cue-delay twin pair in Rerun (claim 7 of the report): the drive's and its twin's frames with their marks,
the network's predictions from each history, and how far each layer's state R_l has parted between them.

Entity paths (on the `step` and `sim_time` timelines): `twin/drive/{frame,predicted,marks}` and
`twin/twin/{frame,predicted,marks}` (the marks as an RGB image: cue yellow, probe cyan, on the frame); per
layer `twin/layer_<l>/state_difference` (Scalars: the mean squared difference of R_l between the two
histories; 0 until the first cue, above 0 while the network keeps it) and `twin/layer_<l>/difference` (an image
of that difference over the layer's map); `twin/probe_onset` (Scalars: 1 at a probe's first frame, 0 elsewhere)
and `twin/gain` (the probe-pixel gain at each onset).
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz.images import log_image_format, send_images, to_gray_u8
from viz.paths import control_indexes

ROOT = "twin"
_CUE, _PROBE = (255, 210, 0), (0, 200, 255)


def _marked(frames: np.ndarray, marks: np.ndarray, roles: dict[int, int]) -> np.ndarray:
    """(T, H, W, 3) uint8: the frame in grey with cue pixels yellow and probe pixels cyan."""
    grey = (np.asarray(frames, dtype=np.float32) * 255).astype(np.uint8)
    rgb = np.repeat(grey[..., None], 3, axis=-1)
    for mark, role in roles.items():
        rgb[marks == mark] = _CUE if role == 0 else _PROBE
    return rgb


def twin_blueprint(num_layers: int) -> rrb.Blueprint:
    images = [rrb.Spatial2DView(origin=f"{ROOT}/{side}/{what}", name=f"{side} {what}")
              for side in ("drive", "twin") for what in ("marks", "predicted")]
    layers = [rrb.TimeSeriesView(origin=f"{ROOT}/layer_{l}", name=f"layer {l} state difference",
                                 contents=[f"{ROOT}/layer_{l}/state_difference"]) for l in range(1, num_layers + 1)]
    maps = [rrb.Spatial2DView(origin=f"{ROOT}/layer_{l}/difference", name=f"layer {l} difference map")
            for l in range(1, num_layers + 1)]
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*images), rrb.Horizontal(*maps),
                                      rrb.Horizontal(*layers, rrb.TimeSeriesView(origin=f"{ROOT}/events", name="probe onsets and gains"))),
                         collapse_panels=True)


def log_twin_pair(stream: rr.RecordingStream, *, frames: np.ndarray, twin_frames: np.ndarray, predicted: np.ndarray,
                  twin_predicted: np.ndarray, marks: np.ndarray, twin_marks: np.ndarray, roles: dict[int, int],
                  states: list[np.ndarray], twin_states: list[np.ndarray], onsets: list[int], gains: list[float],
                  dt_s: float) -> None:
    """Frames (T, H, W) {0, 1}; predictions (T, H, W) of each frame from its history; mark images (T, H, W)
    (-1 none) and `roles` {mark id: 0 cue, 1 probe}; per layer R_l (T, C, h, w) from each history."""
    t = len(frames)
    steps = np.arange(t)
    indexes = control_indexes(steps, steps * dt_s)
    h, w = frames.shape[1:]
    for side, f, p, m in (("drive", frames, predicted, marks), ("twin", twin_frames, twin_predicted, twin_marks)):
        log_image_format(stream, f"{ROOT}/{side}/frame", h, w, rgb=False)
        send_images(stream, f"{ROOT}/{side}/frame", indexes, to_gray_u8(f))
        log_image_format(stream, f"{ROOT}/{side}/predicted", h, w, rgb=False)
        send_images(stream, f"{ROOT}/{side}/predicted", indexes, to_gray_u8(p))
        log_image_format(stream, f"{ROOT}/{side}/marks", h, w, rgb=True)
        send_images(stream, f"{ROOT}/{side}/marks", indexes, _marked(f, m, roles))
    for l, (own, other) in enumerate(zip(states, twin_states), start=1):
        diff = ((own - other) ** 2).mean(axis=1)  # (T, h, w)
        stream.send_columns(f"{ROOT}/layer_{l}/state_difference", indexes=indexes,
                            columns=rr.Scalars.columns(scalars=diff.reshape(t, -1).mean(1).astype(np.float64)),
                            strict=True)
        top = max(float(diff.max()), 1e-12)
        log_image_format(stream, f"{ROOT}/layer_{l}/difference", *diff.shape[1:], rgb=False)
        send_images(stream, f"{ROOT}/layer_{l}/difference", indexes, to_gray_u8(diff / top))
    onset = np.zeros(t)
    onset[[k for k in onsets if 0 <= k < t]] = 1.0
    stream.send_columns(f"{ROOT}/events/probe_onset", indexes=indexes, columns=rr.Scalars.columns(scalars=onset),
                        strict=True)
    if onsets:
        at = [k for k in onsets if 0 <= k < t]
        stream.send_columns(f"{ROOT}/events/gain", indexes=control_indexes(np.array(at), np.array(at) * dt_s),
                            columns=rr.Scalars.columns(scalars=np.asarray(gains[:len(at)], dtype=np.float64)),
                            strict=True)
