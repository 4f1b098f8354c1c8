"""`linetracer-inspect PATH [--json]`: the summary of any trajectory dataset (what `linetracer-collect`
prints at the end): episodes and frames per variant, laps completed, line losses."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import tyro

from collect.parsing import parse

PROG = "linetracer-inspect"


@dataclass(frozen=True)
class InspectConfig:
    """Summarise a trajectory dataset."""

    path: tyro.conf.Positional[str]
    """The dataset directory (a zarr v3 store written by linetracer-collect), or its URL (s3://...)."""
    json: bool = False
    """Print the summary as JSON (for scripts) instead of a table."""

    def __post_init__(self) -> None:
        if not str(self.path).strip():
            raise ValueError(f"InspectConfig.path must be a path, got {self.path!r}")


def run(cfg: InspectConfig) -> dict:
    from collect.dataset import open_dataset
    from collect.summary import summarize

    return summarize(open_dataset(cfg.path))


def main(argv: Sequence[str] | None = None) -> int:
    cfg = parse(InspectConfig, argv, PROG)
    from collect.errors import DatasetError
    from collect.summary import format_summary

    try:
        summary = run(cfg)
    except DatasetError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=2) if cfg.json else format_summary(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
