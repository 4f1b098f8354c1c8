"""Recording and reading trajectory datasets (zarr v3): `linetracer-collect`, `linetracer-inspect`,
and the reader the trainer uses.

    from collect import open_dataset
    ds = open_dataset("data/lt.zarr")
    train_ids, val_ids = ds.split(val_fraction=0.2)
    frames, actions = ds.windows(train_ids, length=16).get(0)

Dataset keys are constants in `collect.keys`. The names below load on first use: recording workers
import `collect.record` and must not pay for zarr, which only the parent writes with.
"""

from importlib import import_module

_EXPORTS = {
    "CollectConfig": "collect.config",
    "Dataset": "collect.dataset",
    "DatasetError": "collect.keys",
    "EpisodeRecord": "collect.record",
    "ProbeEvent": "collect.twins",
    "TwinArrays": "collect.twins",
    "Windows": "collect.dataset",
    "format_summary": "collect.inspect",
    "open_dataset": "collect.dataset",
    "run": "collect.runner",
    "summarize": "collect.inspect",
    "twin_arrays": "collect.twins",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'collect' has no attribute {name!r}")
