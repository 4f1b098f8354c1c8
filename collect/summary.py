"""What a dataset holds, per variant: episodes, frames, laps completed, line losses (as a dict and text)."""

from __future__ import annotations

import numpy as np

from collect import keys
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
    return "\n".join([head, *lines, f"fingerprint {summary['fingerprint'][:16]}"])
