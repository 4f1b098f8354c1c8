"""Reading back what viz wrote: rows per entity, column values and the blueprint's views, from the .rrd
itself (rerun.chunk.RrdReader); the CLI check every written file must pass; small synthetic inputs."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from viz import sink


@dataclass
class Recording:
    rows: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    """Temporal rows per entity path (leading slash dropped)."""
    static: set[str] = field(default_factory=set)
    batches: dict[str, list] = field(default_factory=lambda: defaultdict(list))
    """Temporal record batches per entity."""

    def column(self, entity: str, name: str) -> list:
        """One column of an entity's temporal rows (chunk by chunk)."""
        out = []
        for batch in self.batches[entity]:
            if name in batch.schema.names:
                out.extend(_values(batch, name))
        return out

    def rows_by(self, entity: str, index: str, name: str) -> dict:
        """index value -> that row's `name` value."""
        out = {}
        for batch in self.batches[entity]:
            if name in batch.schema.names and index in batch.schema.names:
                out.update(zip(_values(batch, index), _values(batch, name), strict=True))
        return out


def _values(batch: pa.RecordBatch, name: str) -> list:
    column = batch.column(name)
    if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
        column = column.cast(pa.int64())  # nanoseconds; to_pylist would round to microseconds
    return column.to_pylist()


@dataclass
class Blueprint:
    views: list[dict]
    """class, name, origin of every view."""
    time_panel_timeline: str | None
    override_paths: set[str]
    """Entity paths that carry a per-entity override in some view."""
    tensor_slices: list[dict] = field(default_factory=list)


def read_recording(path: Path) -> Recording:
    reader = RrdReader(str(path))
    rec = Recording()
    for chunk in reader.store().stream():
        entity = chunk.entity_path.lstrip("/")
        if chunk.is_static:
            rec.static.add(entity)
        else:
            rec.rows[entity] += chunk.num_rows
            rec.batches[entity].append(chunk.to_record_batch())
    return rec


def read_blueprint(path: Path) -> Blueprint:
    reader = RrdReader(str(path))
    stores = reader.blueprints()
    assert len(stores) == 1, f"expected one blueprint in {path}, found {len(stores)}"
    views, timeline, overrides, slices = [], None, set(), []
    for chunk in reader.store(store=stores[0]).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names

        def first(col: str):
            return batch.column(col).to_pylist()[0]

        if "ViewBlueprint:class_identifier" in names:
            views.append({"class": first("ViewBlueprint:class_identifier")[0],
                          "name": (first("ViewBlueprint:display_name") or [None])[0]
                          if "ViewBlueprint:display_name" in names else None,
                          "origin": first("ViewBlueprint:space_origin")[0], "id": chunk.entity_path})
        if "TimePanelBlueprint:timeline" in names:
            timeline = first("TimePanelBlueprint:timeline")[0]
        if "/overrides/" in chunk.entity_path:
            overrides.add(chunk.entity_path.split("/overrides/")[1].removesuffix("/visualizers"))
        if "TensorSliceSelection:indices" in names:
            slices.append({"view": chunk.entity_path.split("/TensorSliceSelection")[0],
                           "indices": first("TensorSliceSelection:indices")})
    return Blueprint(views, timeline, overrides, slices)


def assert_verified(path: Path) -> None:
    ok, message = sink.verify_rrd(path)
    assert ok, f"rerun rrd verify rejected {path}: {message}"


def assert_views_have_data(blueprint: Blueprint, rec: Recording) -> None:
    """Every view's origin is an entity that was logged, or a parent of one: a misspelt path in a layout
    would otherwise open as an empty panel."""
    logged = set(rec.rows) | rec.static
    for view in blueprint.views:
        origin = view["origin"].strip("/")
        assert any(e == origin or e.startswith(origin + "/") for e in logged), \
            f"view {view['name']!r} shows {origin!r}, which holds no data"


def footprint_car(rows: int = 8, cols: int = 12) -> np.ndarray:
    """The default camera's floor patch (`robot.CameraSpec.footprint_car`): 1 cm pixels, 12-20 cm ahead of
    the axle, row 0 the far edge."""
    x = 0.195 - 0.01 * np.arange(rows)  # (H,) forward
    y = 0.005 * (cols - 1) - 0.01 * np.arange(cols)  # (W,) left is positive
    xx, yy = np.meshgrid(x, y, indexing="ij")
    return np.stack([xx, yy], axis=-1)  # (H, W, 2)


def circle_track(radius_m: float = 1.0, points: int = 100) -> list[np.ndarray]:
    a = np.linspace(0.0, 2 * np.pi, points)
    return [np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1)]
