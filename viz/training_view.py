"""Training in Rerun: loss curves on `train_step`, and at intervals one validation sequence with the model's
internals, its frames on `val_frame` and `train_step`, its per-frame series as bar charts (see `viz.paths`).

A logged sequence shows, per frame t: the frame, the prediction of it (made from frames < t), their
overlay of hits, misses and false alarms, the commands, each layer's attention over its N generative
units, every unit's representation R^d_l (a Tensor per layer: unit, channel, height, width), the image
each unit alone would generate, and the step-to-step change of each layer's representation. Train
losses are buffered (the viewer sees them up to `flush_every` steps late) and sent with `send_columns`;
a sequence costs a handful of `send_columns` calls plus
one Tensor row per layer and frame (Rerun 0.41 cannot batch Tensors).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from viz import images, paths
from viz.blueprints import representation_tensor_views, unit_colors
from viz.sink import RerunSink

# ConvLSTM outputs o * tanh(c) lie in (-1, 1): a fixed range keeps a colour meaning the same value in
# every frame and every logged sequence.
REPRESENTATION_RANGE = (-1.0, 1.0)
TENSOR_DIMS = ("unit", "channel", "height", "width")
SPLITS = ("train", "validation")
BAR_GROUP_WIDTH = 0.8  # of a frame's slot on the x axis, shared by the bars of its series
COMMAND_COLORS = ((230, 90, 90), (90, 140, 230))  # left, right
ERROR_COLORS = ((230, 159, 0), (150, 150, 150))  # the model, copy-last-frame


class TrainingView:
    """The training logger: logs one run to `sink`'s stream (a `viz.RerunSink`, or a stream; None or the `none`
    sink: logs nothing). `num_layers` error layers; `internals`: the model has layers of `num_units`
    generative units whose attention and representations the validation sequences carry (else they carry the
    frames, predictions and commands only). Call `close` at the end: it flushes and closes the sink."""

    def __init__(self, sink, num_layers: int, num_units: int, flush_every: int = 50,
                 internals: bool = True) -> None:
        if num_layers < 1 or num_units < 1:
            raise ValueError(f"TrainingView needs num_layers, num_units >= 1, got {num_layers}, {num_units}")
        if flush_every < 1:
            raise ValueError(f"TrainingView.flush_every must be >= 1, got {flush_every}")
        self.sink = sink if isinstance(sink, RerunSink) else None
        self.stream = sink.stream if isinstance(sink, RerunSink) else sink
        self.num_layers = num_layers
        self.num_units = num_units
        self.internals = internals
        self.flush_every = flush_every
        self._train_steps: list[int] = []
        self._train_losses: list[float] = []
        self._train_layers: list[list[float]] = []
        self._next_val_frame = 0
        self._image_shape: tuple[int, int] | None = None
        if self.stream is not None:
            self._log_static_series()

    # --- losses ------------------------------------------------------------------------------------
    def log_train_loss(self, train_step: int, loss: float, layer_errors: Sequence[float] | None = None) -> None:
        """Buffered; sent every `flush_every` calls. `layer_errors`: one mean error per layer."""
        if self.stream is None:
            return
        self._check_layers(layer_errors, "layer_errors")
        self._train_steps.append(int(train_step))
        self._train_losses.append(float(loss))
        self._train_layers.append([float(v) for v in layer_errors] if layer_errors is not None else [])
        if len(self._train_steps) >= self.flush_every:
            self.flush()

    def log_validation_loss(self, train_step: int, loss: float, layer_errors: Sequence[float] | None = None) -> None:
        if self.stream is None:
            return
        self._check_layers(layer_errors, "layer_errors")
        self._send_losses("validation", [int(train_step)], [float(loss)],
                          [[float(v) for v in layer_errors]] if layer_errors is not None else [[]])

    def log_activity(self, train_step: int, temporal_std_ratio: Sequence[float],
                     constant_targets: Sequence[float | None]) -> None:
        """Per layer: the temporal std of R_l relative to layer 1's and the fraction of constant target
        channels (None for the frame layer, which has no learned target)."""
        if self.stream is None:
            return
        self.stream.set_time(paths.TIMELINE_TRAIN_STEP, sequence=int(train_step))
        for layer, (ratio, constant) in enumerate(zip(temporal_std_ratio, constant_targets)):
            self.stream.log(paths.activity_path("temporal_std_ratio", layer), rr.Scalars(float(ratio)))
            if constant is not None:
                self.stream.log(paths.activity_path("constant_targets", layer), rr.Scalars(float(constant)))

    def flush(self) -> None:
        if self.stream is None or not self._train_steps:
            return
        self._send_losses("train", self._train_steps, self._train_losses, self._train_layers)
        self._train_steps, self._train_losses, self._train_layers = [], [], []

    def close(self) -> None:
        self.flush()
        if self.sink is not None:
            self.sink.close()

    # --- one validation sequence -------------------------------------------------------------------
    def log_validation_sequence(
        self,
        train_step: int,
        frames: np.ndarray,
        predictions: np.ndarray,
        actions: np.ndarray,
        attention: Sequence[np.ndarray],
        unit_outputs: Sequence[np.ndarray],
        unit_images: Sequence[np.ndarray],
        representation_change: Sequence[np.ndarray] | None = None,
    ) -> None:
        """One sequence of T frames (one batch element, numpy).

        frames (T, H, W) {0, 1} and predictions (T, H, W) in [0, 1] (a channel axis of 1 is accepted),
        predictions[t] predicting frames[t]; actions (T, 2); per layer l (bottom first): attention
        (T, N), unit_outputs (T, N, C_l, h_l, w_l), unit_images (T, N, C'_l, h_l, w_l) with C'_0 = 1, and
        optionally representation_change (T,) (non-finite entries, e.g. at t = 0, are skipped).
        """
        if self.stream is None:
            return
        frames = images.squeeze_channel(frames, "frames", 3)
        predictions = images.squeeze_channel(predictions, "predictions", 3)
        t, h, w = frames.shape
        self._check_sequence(t, (h, w), predictions, actions, attention, unit_outputs, unit_images,
                             representation_change)
        if self._image_shape is None:
            self._log_static_images(h, w)
        elif self._image_shape != (h, w):
            raise ValueError(f"log_validation_sequence: frames are {h}x{w}, earlier sequences {self._image_shape}")

        start = self._next_val_frame
        val_frame = start + np.arange(t)
        with_step = [rr.TimeColumn(paths.TIMELINE_VAL_FRAME, sequence=val_frame),
                     rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=np.full(t, int(train_step)))]
        self._log_frames(with_step, frames, predictions)
        self._log_sequence_series(int(train_step), start, frames, predictions, actions, attention,
                                  representation_change)
        self._log_units(val_frame, int(train_step), unit_outputs, unit_images)
        self._log_summary(int(train_step), attention, representation_change)
        self._next_val_frame = start + t + 1

    # --- helpers, one per stream -------------------------------------------------------------------
    def _send_losses(self, split: str, steps: list[int], losses: list[float], layers: list[list[float]]) -> None:
        index = [rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=steps)]
        total = paths.LOSS_TRAIN if split == "train" else paths.LOSS_VALIDATION
        self.stream.send_columns(total, indexes=index, columns=rr.Scalars.columns(scalars=losses), strict=True)
        rows = [i for i, row in enumerate(layers) if row]
        if not rows:
            return
        values = np.array([layers[i] for i in rows], dtype=np.float64)  # (n, L)
        layer_index = [rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=[steps[i] for i in rows])]
        for layer in range(self.num_layers):
            self.stream.send_columns(paths.layer_error_path(split, layer), indexes=layer_index,
                                     columns=rr.Scalars.columns(scalars=values[:, layer]), strict=True)

    def _log_frames(self, indexes: list[rr.TimeColumn], frames: np.ndarray, predictions: np.ndarray) -> None:
        images.send_images(self.stream, paths.VALIDATION_FRAME, indexes, images.to_gray_u8(frames))
        images.send_images(self.stream, paths.VALIDATION_PREDICTED, indexes, images.to_gray_u8(predictions))
        images.send_images(self.stream, paths.VALIDATION_DIFF, indexes, images.diff_overlay(frames, predictions))

    def _log_sequence_series(self, train_step: int, start: int, frames: np.ndarray, predictions: np.ndarray,
                             actions: np.ndarray, attention: Sequence[np.ndarray],
                             representation_change: Sequence[np.ndarray] | None) -> None:
        """The sequence's per-frame series as bar charts over its frames (see `viz.paths`), on both timelines."""
        self.stream.set_time(paths.TIMELINE_TRAIN_STEP, sequence=train_step)
        self.stream.set_time(paths.TIMELINE_VAL_FRAME, sequence=start)
        t = len(frames)
        commands = np.asarray(actions, dtype=np.float64)  # (T, 2)
        self._bars(paths.VALIDATION_COMMAND, ("left", "right"), commands.T, COMMAND_COLORS)
        if t > 1:
            # t = 0 is predicted from the empty initial state and is never scored, as in the loss.
            f = frames.astype(np.float64)
            model = np.abs(f[1:] - predictions[1:]).mean(axis=(1, 2))  # (T-1,)
            copy_last = np.abs(f[1:] - f[:-1]).mean(axis=(1, 2))  # (T-1,)
            self._bars(paths.VALIDATION_FRAME_ERROR, ("model", "copy_last"), np.stack([model, copy_last]),
                       ERROR_COLORS, first_frame=1)
        for layer, weights in enumerate(attention):
            self._bars(paths.validation_attention_path(layer), [f"unit{d}" for d in range(self.num_units)],
                       np.asarray(weights, dtype=np.float64).T, unit_colors(self.num_units))  # (N, T)
        changes = [np.nan_to_num(np.asarray(c, dtype=np.float64)) for c in (representation_change or ())]
        if changes:
            self._bars(paths.VALIDATION_CHANGE, [f"layer{layer}" for layer in range(len(changes))], np.stack(changes),
                       unit_colors(len(changes)))
        self.stream.reset_time()

    def _bars(self, group: str, names: Sequence[str], values: np.ndarray, colors: Sequence[tuple[int, int, int]],
              first_frame: int = 0) -> None:
        """One BarChart per series (values (S, n), frames first_frame..), side by side at each frame."""
        width = BAR_GROUP_WIDTH / len(names)
        frames = first_frame + np.arange(values.shape[1], dtype=np.float64)
        for i, (name, color) in enumerate(zip(names, colors)):
            offset = (i - (len(names) - 1) / 2) * width
            self.stream.log(paths.validation_series_path(group, name),
                            rr.BarChart(values[i], abscissa=frames + offset, widths=np.full(len(frames), width),
                                        color=color), strict=True)

    def _log_units(self, val_frame: np.ndarray, train_step: int, unit_outputs: Sequence[np.ndarray],
                   unit_images: Sequence[np.ndarray]) -> None:
        for layer, outputs in enumerate(unit_outputs):
            self._send_tensors(paths.representation_path(layer), val_frame, train_step, outputs, REPRESENTATION_RANGE)
        with_step = [rr.TimeColumn(paths.TIMELINE_VAL_FRAME, sequence=val_frame),
                     rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=np.full(len(val_frame), train_step))]
        for layer, generated in enumerate(unit_images):
            generated = np.asarray(generated)
            if layer == 0:
                for unit in range(self.num_units):
                    images.send_images(self.stream, paths.generated_image_path(0, unit), with_step,
                                       images.to_gray_u8(generated[:, unit, 0]))
            else:
                self._send_tensors(paths.generated_tensor_path(layer), val_frame, train_step, generated, None)

    def _send_tensors(self, path: str, val_frame: np.ndarray, train_step: int, values: np.ndarray,
                      value_range: tuple[float, float] | None) -> None:
        values = np.asarray(values, dtype=np.float32)  # (T, N, C, h, w)
        for k, frame in enumerate(val_frame):
            indexes = [rr.TimeColumn(paths.TIMELINE_VAL_FRAME, sequence=[frame]),
                       rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=[train_step])]
            columns = rr.Tensor.columns(data=rr.encodings.TensorData(array=values[k], dim_names=TENSOR_DIMS),
                                        value_range=None if value_range is None else [value_range])
            self.stream.send_columns(path, indexes=indexes, columns=columns, strict=True)

    def _log_summary(self, train_step: int, attention: Sequence[np.ndarray],
                     representation_change: Sequence[np.ndarray] | None) -> None:
        index = [rr.TimeColumn(paths.TIMELINE_TRAIN_STEP, sequence=[train_step])]
        for layer, weights in enumerate(attention):
            mean = np.asarray(weights, dtype=np.float64).mean(axis=0)[None]  # (1, N)
            self.stream.send_columns(paths.summary_attention_path(layer), indexes=index,
                                     columns=rr.Scalars.columns(scalars=mean), strict=True)
        for layer, change in enumerate(() if representation_change is None else representation_change):
            change = np.asarray(change, dtype=np.float64)
            change = change[np.isfinite(change)]
            if change.size:
                self.stream.send_columns(paths.summary_change_path(layer), indexes=index,
                                         columns=rr.Scalars.columns(scalars=[change.mean()]), strict=True)

    def _log_static_series(self) -> None:
        log = self.stream.log
        names = [f"unit {d}" for d in range(self.num_units)]
        colors = unit_colors(self.num_units)
        log(paths.LOSS_TRAIN, rr.SeriesLines(names="train", colors=(90, 140, 230)), static=True, strict=True)
        log(paths.LOSS_VALIDATION, rr.SeriesLines(names="validation", colors=(230, 159, 0), widths=2.0),
            static=True, strict=True)
        for layer in range(self.num_layers):
            for split in SPLITS:
                log(paths.layer_error_path(split, layer), rr.SeriesLines(names=f"L{layer} {split}"),
                    static=True, strict=True)
            if not self.internals:
                continue
            log(paths.summary_attention_path(layer),
                rr.SeriesLines(names=[f"L{layer} {n}" for n in names], colors=colors), static=True, strict=True)
            log(paths.summary_change_path(layer), rr.SeriesLines(names=f"L{layer}"), static=True, strict=True)

    def _log_static_images(self, h: int, w: int) -> None:
        self._image_shape = (h, w)
        for path in (paths.VALIDATION_FRAME, paths.VALIDATION_PREDICTED):
            images.log_image_format(self.stream, path, h, w, rgb=False)
        images.log_image_format(self.stream, paths.VALIDATION_DIFF, h, w, rgb=True)
        for unit in range(self.num_units if self.internals else 0):
            images.log_image_format(self.stream, paths.generated_image_path(0, unit), h, w, rgb=False)

    def _check_layers(self, values: Sequence | None, name: str) -> None:
        if values is not None and len(values) != self.num_layers:
            raise ValueError(f"{name} needs one entry per layer ({self.num_layers}), got {len(values)}")

    def _check_sequence(self, t: int, frame_shape: tuple[int, int], predictions: np.ndarray, actions: np.ndarray,
                        attention: Sequence[np.ndarray], unit_outputs: Sequence[np.ndarray],
                        unit_images: Sequence[np.ndarray], representation_change: Sequence[np.ndarray] | None) -> None:
        if predictions.shape != (t, *frame_shape) or np.shape(actions) != (t, 2):
            raise ValueError(f"log_validation_sequence: predictions {predictions.shape} and actions "
                             f"{np.shape(actions)} must be (T, H, W) and (T, 2) for frames {(t, *frame_shape)}")
        for name, per_layer in (("attention", attention), ("unit_outputs", unit_outputs),
                                ("unit_images", unit_images), ("representation_change", representation_change)):
            if per_layer is None or (not self.internals and not len(per_layer)):
                continue
            self._check_layers(per_layer, name)
            for layer, value in enumerate(per_layer):
                shape = np.shape(value)
                if shape[:1] != (t,) or (name != "representation_change" and shape[1:2] != (self.num_units,)):
                    raise ValueError(f"log_validation_sequence: {name}[{layer}] must be (T={t}, N={self.num_units}, "
                                     f"...), got {shape}")
        if self.internals and np.shape(unit_images[0])[2:] != (1, *frame_shape):
            raise ValueError(f"log_validation_sequence: unit_images[0] must be (T, N, 1, {frame_shape[0]}, "
                             f"{frame_shape[1]}), an image per unit, got {np.shape(unit_images[0])}")


def training_blueprint(num_layers: int, num_units: int, internals: bool = True) -> rrb.Blueprint:
    """Tabs: losses; the validation sequence; one per layer with its units (`internals`: a model with layers;
    else the losses and the sequence's frames, predictions, commands and errors only). Opens on `train_step`
    at the latest step; the side panels start collapsed, so that the views get the window's width."""
    if not internals:
        return _flat_blueprint()
    losses = rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(origin=paths.LOSS, name="Loss"),
            rrb.TimeSeriesView(origin=paths.LAYER_ERROR, name="Mean error units per layer"),
            rrb.TimeSeriesView(origin=paths.ACTIVITY, name="Layer activity (R_l std / L1's; constant targets)"),
        ),
        rrb.Horizontal(
            *[rrb.TimeSeriesView(origin=paths.summary_attention_path(layer), name=f"L{layer} mean attention")
              for layer in range(num_layers)],
            rrb.TimeSeriesView(origin=paths.SUMMARY_CHANGE, name="Mean representation change"),
        ),
        name="Losses",
    )
    sequence = rrb.Vertical(
        _sequence_images(),
        rrb.Horizontal(
            rrb.BarChartView(origin=paths.VALIDATION_COMMAND, name="Wheel command per frame (rad/s)"),
            rrb.BarChartView(origin=paths.VALIDATION_FRAME_ERROR, name="Pixel error per frame"),
            rrb.BarChartView(origin=paths.VALIDATION_CHANGE, name="Representation change per frame"),
        ),
        rrb.Horizontal(*[rrb.BarChartView(origin=paths.validation_attention_path(layer), name=f"L{layer} attention")
                         for layer in range(num_layers)]),
        row_shares=[2, 1, 1],
        name="Validation sequence",
    )
    layers = [_layer_tab(layer, num_units) for layer in range(num_layers)]
    return rrb.Blueprint(rrb.Tabs(losses, sequence, *layers), *_panels())


def _sequence_images() -> rrb.Horizontal:
    return rrb.Horizontal(
        rrb.Spatial2DView(origin=paths.VALIDATION_FRAME, name="Frame"),
        rrb.Spatial2DView(origin=paths.VALIDATION_PREDICTED, name="Prediction"),
        rrb.Spatial2DView(origin=paths.VALIDATION_DIFF, name="Diff: white hit, orange miss, blue false alarm"),
    )


def _panels() -> list:
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(timeline=paths.TIMELINE_TRAIN_STEP, play_state="following", state="collapsed")]


def _flat_blueprint() -> rrb.Blueprint:
    """A model without layers: its losses, and its validation sequences' frames, predictions and commands."""
    losses = rrb.Horizontal(rrb.TimeSeriesView(origin=paths.LOSS, name="Loss"),
                            rrb.TimeSeriesView(origin=paths.LAYER_ERROR, name="Mean error units"), name="Losses")
    sequence = rrb.Vertical(
        _sequence_images(),
        rrb.Horizontal(
            rrb.BarChartView(origin=paths.VALIDATION_COMMAND, name="Wheel command per frame (rad/s)"),
            rrb.BarChartView(origin=paths.VALIDATION_FRAME_ERROR, name="Pixel error per frame"),
        ),
        row_shares=[2, 1], name="Validation sequence",
    )
    return rrb.Blueprint(rrb.Tabs(losses, sequence), *_panels())


def _layer_tab(layer: int, num_units: int) -> rrb.Vertical:
    if layer == 0:
        generated = [rrb.Spatial2DView(origin=paths.generated_image_path(0, unit), name=f"L0 unit {unit} generates")
                     for unit in range(num_units)]
    else:
        generated = representation_tensor_views(paths.generated_tensor_path(layer), layer, num_units, "generates",
                                                colormap="Viridis")
    return rrb.Vertical(
        rrb.Horizontal(*representation_tensor_views(paths.representation_path(layer), layer, num_units, "R")),
        rrb.Horizontal(*generated),
        rrb.Horizontal(
            rrb.BarChartView(origin=paths.validation_attention_path(layer), name=f"L{layer} attention per frame"),
            rrb.BarChartView(origin=paths.validation_change_path(layer), name=f"L{layer} representation change"),
        ),
        name=f"Layer {layer}",
    )
