"""What a dataset holds, and `linetracer-inspect PATH [--json]`, the command that prints it (as
`linetracer-collect` does at the end): per variant, episodes, frames, laps completed, line losses, and
the ranges of what its tracks draw (line width, dashes, tightest turn, forks, crossings), as a dict
(`summarize`) and as text (`format_summary`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import tyro

from collect import keys
from commandline import run_command

if TYPE_CHECKING:  # the command imports the reader (and zarr) only once its flags parse
    from collect.dataset import Dataset


def summarize(ds: Dataset) -> dict:
    """JSON-ready summary of `ds`: totals, one entry per variant, and the collection runs."""
    variants = np.array(ds.episode_variants, dtype=object)
    lengths = ds.episode_lengths
    per_variant = {}
    for name in ds.variants:
        sel = variants == name
        per_variant[name] = {
            "episodes": int(sel.sum()),
            "frames": int(lengths[sel].sum()),
            "laps": int(ds.meta[keys.LAPS][sel].sum()),
            "episodes_with_lap": int(ds.meta[keys.LAP_COMPLETED][sel].sum()),
            "line_losses": int(ds.meta[keys.LINE_LOSSES][sel].sum()),
            "terminated_early": int((lengths[sel] < _planned_steps(ds, sel)).sum()),
            **_track_fact_ranges(ds, sel),
        }
    return {
        "path": str(ds.path),
        "schema_version": ds.attrs["schema_version"],
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "planned_episodes": ds.planned_episodes,
        "complete": ds.complete,
        "laps": int(ds.meta[keys.LAPS].sum()),
        "episodes_with_lap": int(ds.meta[keys.LAP_COMPLETED].sum()),
        "line_losses": int(ds.meta[keys.LINE_LOSSES].sum()),
        "variants": per_variant,
        "runs": [
            {"episodes_planned": run["num_episodes"],
             **{k: run["config"].get(k) for k in ("variants", "episodes", "steps", "seed")}}
            for run in ds.runs
        ],
        "fingerprint": ds.fingerprint(),
    }


def _track_fact_ranges(ds: Dataset, sel: np.ndarray) -> dict:
    """{"track_facts": {key: [lo, hi]}, "track_fact_episodes": n, "dashed_episodes": m} over the selected
    episodes whose facts are known (n of them: a store written before the facts existed and appended to
    since knows only its new episodes'); {} for a store without them. Dash lengths range over the dashed episodes only (None when no
    episode is dashed), a radius over turns (None for straight lines only)."""
    if not all(key in ds.meta for key in keys.TRACK_FACT_SPECS):
        return {}
    known = sel & (ds.meta[keys.FORKS] >= 0)
    dashed = known & (ds.meta[keys.DASH_ON] > 0)
    ranges = {}
    for key in keys.TRACK_FACT_SPECS:
        values = ds.meta[key][dashed if key in (keys.DASH_ON, keys.DASH_OFF) else known]
        values = values[np.isfinite(values)]
        ranges[key] = [values.min().item(), values.max().item()] if len(values) else None
    return {"track_facts": ranges, "track_fact_episodes": int(known.sum()), "dashed_episodes": int(dashed.sum())}


def _planned_steps(ds: Dataset, sel: np.ndarray) -> np.ndarray:
    steps = np.array([run["config"]["steps"] for run in ds.runs], dtype=np.int64)
    return steps[ds.meta[keys.RUN][sel]]


def format_summary(summary: dict) -> str:
    """The summary as a small text table."""
    rows = [("variant", "episodes", "frames", "laps", "with lap", "line losses", "ended early")]
    for name, v in summary["variants"].items():
        rows.append((name, v["episodes"], v["frames"], v["laps"], v["episodes_with_lap"], v["line_losses"],
                     v["terminated_early"]))
    rows.append(("total", summary["episodes"], summary["frames"], summary["laps"], summary["episodes_with_lap"],
                 summary["line_losses"], sum(v["terminated_early"] for v in summary["variants"].values())))
    widths = [max(len(str(r[c])) for r in rows) for c in range(len(rows[0]))]
    lines = [
        "  ".join(str(cell).ljust(w) if c == 0 else str(cell).rjust(w) for c, (cell, w) in enumerate(zip(r, widths)))
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.insert(len(lines) - 1, "  ".join("-" * w for w in widths))
    state = ("complete" if summary["complete"]
             else f"incomplete: {summary['episodes']} of {summary['planned_episodes']} planned episodes")
    head = f"{summary['path']}: {summary['episodes']} episodes, {summary['frames']} frames ({state})"
    return "\n".join([head, *lines, *_format_track_facts(summary), f"fingerprint {summary['fingerprint'][:16]}"])


def _format_track_facts(summary: dict) -> list[str]:
    """The ranges of what the tracks draw, per variant, as a second table (none for older stores)."""
    facts = {name: v for name, v in summary["variants"].items() if "track_facts" in v}
    if not facts:
        return []

    def span(r: list | None, scale: float = 1.0, digits: int = 2) -> str:
        if r is None:
            return "-"
        lo, hi = (f"{v * scale:.{digits}f}" for v in r)
        return lo if lo == hi else f"{lo}-{hi}"

    rows = [("variant", "width cm", "dashed", "dash on/off cm", "min radius m", "forks", "crossings")]
    for name, v in facts.items():
        f = v["track_facts"]
        dash = "-" if not v["dashed_episodes"] else f"{span(f[keys.DASH_ON], 100, 1)}/{span(f[keys.DASH_OFF], 100, 1)}"
        rows.append((name, span(f[keys.LINE_WIDTH], 100, 1), f"{v['dashed_episodes']}/{v['track_fact_episodes']}", dash,
                     span(f[keys.MIN_RADIUS]), span(f[keys.FORKS], digits=0), span(f[keys.CROSSINGS], digits=0)))
    widths = [max(len(str(r[c])) for r in rows) for c in range(len(rows[0]))]
    lines = ["  ".join(str(cell).ljust(w) if c == 0 else str(cell).rjust(w) for c, (cell, w) in enumerate(zip(r, widths)))
             for r in rows]
    return ["", "tracks (ranges over each variant's episodes; dashed: of the episodes with known tracks)", lines[0], "  ".join("-" * w for w in widths),
            *lines[1:], ""]


# --- the command -----------------------------------------------------------------------------------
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

    return summarize(open_dataset(cfg.path))


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(PROG, InspectConfig, argv, _print_summary)


def _print_summary(cfg: InspectConfig) -> None:
    summary = run(cfg)
    print(json.dumps(summary, indent=2) if cfg.json else format_summary(summary))


if __name__ == "__main__":
    raise SystemExit(main())
