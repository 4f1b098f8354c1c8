"""What a dataset holds, and `linetracer-inspect PATH [--json] [--verify]`, the command that prints it (as
`linetracer-collect` does at the end): per variant, episodes, frames, laps completed, line losses, and
the ranges of what its tracks draw (line width, dashes, tightest turn, forks, crossings); whether it
records twin drives and how many probe onsets of each delay they hold; as a dict (`summarize`) and as
text (`format_summary`).

`--verify` (`verify`) first reads every chunk of every array up to the commit, one chunk at a time, and
checks what the layout says the values must be: frames and line sensors 0 or 1, finite numbers, episode
and frame indices that agree with meta/episode_ends, times that start at 0 and rise, labels inside their
vocabularies; in a store with twins, twin frames 0 or 1, mark ids and facts in their ranges, a frame's mark
-1 exactly where its pixels see none, and twin frames that differ from the frames only at mark pixels.
A chunk that does not decode, or values that break a rule, name the episodes they belong to;
any is a `DatasetError` (exit 2). Without it, a chunk that decodes to wrong values is found only when
training reads them."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import tyro

from collect import keys
from collect.keys import DatasetError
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
        "twins": _twin_summary(ds),
        "fingerprint": ds.fingerprint(),
    }


def _twin_summary(ds: Dataset) -> dict | None:
    """{"episodes": with a probe onset, "probe_events": {delay: count}} of a store with twins, else None."""
    if not ds.has_twins:
        return None
    from collect.twins import events_per_delay

    per_episode = [ds.probe_events(e) for e in range(ds.num_episodes)]
    counts = events_per_delay(e for events in per_episode for e in events)
    return {"episodes": sum(bool(events) for events in per_episode),
            "probe_events": {str(d): n for d, n in counts.items()}}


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
    twins = summary.get("twins")
    if twins is None:
        twin_line = "twins: none recorded"
    else:
        events = ", ".join(f"D={d}: {n}" for d, n in twins["probe_events"].items()) or "none"
        twin_line = f"twins: recorded; probe onsets in {twins['episodes']} episodes, per delay (steps) {events}"
    return "\n".join([head, *lines, *_format_track_facts(summary), twin_line,
                      f"fingerprint {summary['fingerprint'][:16]}"])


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


# --- verifying every chunk ------------------------------------------------------------------------
# Per data key, what its values must be: "binary" (0 or 1), "finite", or a vocabulary whose indices it holds
# (with the lowest index allowed).
_DATA_RULES = {
    keys.IMAGE: "binary", keys.LINE_SENSORS: "binary", keys.WHEEL_VELOCITY: "finite", keys.POSE: "finite",
    keys.ACTION: "finite", keys.TIMESTAMP: "finite", keys.LABEL_CROSS_TRACK: "finite",
    keys.LABEL_LINE: (keys.VOCAB_LINE, 0), keys.LABEL_JUNCTION: (keys.VOCAB_JUNCTION, keys.NO_JUNCTION),
    keys.LABEL_BRANCH_CHOICE: (keys.VOCAB_BRANCH, 0),
    # The twin arrays: ids from NO_MARK up, a role index of robot.marks.MARK_ROLES, a side of -1, 0, +1.
    keys.IMAGE_TWIN: "binary", keys.MARK_IMAGE: "id", keys.MARK_IMAGE_TWIN: "id", keys.MARK: "id",
    keys.MARK_PAIR: "id", keys.MARK_DELAY: "id", keys.MARK_ROLE: ("values", (-1, 0, 1)),
    keys.MARK_SIDE: ("values", (-1, 0, 1)),
}
# Read together, chunk by chunk, to check how the twin arrays agree (`_twin_disagreement`).
_TWIN_CHECKED = (keys.IMAGE, keys.IMAGE_TWIN, keys.MARK_IMAGE, keys.MARK_IMAGE_TWIN, keys.MARK, keys.MARK_ROLE,
                 keys.MARK_PAIR, keys.MARK_SIDE, keys.MARK_DELAY, keys.MARK_ONSET)
_META_VOCABS = {keys.VARIANT: keys.VOCAB_VARIANT, keys.TRACK: keys.VOCAB_TRACK}


def verify(path) -> dict:
    """Read every committed chunk of the store at `path` and check its values (module docstring); returns
    {"arrays", "chunks", "frames", "episodes"} read. A `DatasetError` names the corrupt episodes and why."""
    from collect.store import as_location, check_episode_ends, open_arrays, open_group

    path = as_location(path)
    _, attrs = open_group(path, mode="r")
    commit, vocab = attrs["commit"], attrs["vocab"]
    arrays = open_arrays(path, _, commit)
    n, e = commit["num_frames"], commit["num_episodes"]
    problems: dict[str, list[str]] = {}  # why -> the episodes it hit, as text
    bad = np.zeros(e, dtype=bool)
    meta = {}
    for name, arr in arrays.items():
        if name.startswith(keys.META_GROUP + "/"):
            try:
                meta[name.split("/", 1)[1]] = np.asarray(arr[:e])
            except Exception as err:  # zarr raises many kinds for a chunk that does not decode
                raise DatasetError(f"{path}: corrupt store, cannot read {name} ({type(err).__name__}: "
                                   f"{' '.join(str(err).split())[:200]})") from None
    ends = meta[keys.EPISODE_ENDS]
    check_episode_ends(path, ends, n)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    episode_of = np.repeat(np.arange(e), np.diff(ends, prepend=0))  # (N,) the episode of every frame
    frame_of = np.arange(n) - starts[episode_of]  # (N,) k within its episode
    for key, index in _META_VOCABS.items():
        wrong = (meta[key] < 0) | (meta[key] >= len(vocab[index]))
        _flag(problems, bad, wrong, f"meta/{key} outside its vocabulary")
    if keys.CUE_SIDES in meta:
        _flag(problems, bad, meta[keys.CUE_SIDES] < keys.NO_CUE_SIDES, f"meta/{keys.CUE_SIDES} below -1")
    chunks = 0
    for name, arr in arrays.items():
        group, key = name.split("/", 1)
        if group != keys.DATA_GROUP:
            continue
        size = arr.chunks[0]
        for lo in range(0, n, size):
            hi = min(lo + size, n)
            chunks += 1
            hit = np.zeros(e, dtype=bool)
            try:
                values = np.asarray(arr[lo:hi])
            except Exception as err:
                hit[np.unique(episode_of[lo:hi])] = True
                _flag(problems, bad, hit, f"{name} chunk {lo // size} unreadable ({type(err).__name__})")
                continue
            wrong = _broken(key, values, lo, episode_of, frame_of, vocab)
            if wrong.any():
                hit[np.unique(episode_of[lo:hi][wrong])] = True
                _flag(problems, bad, hit, f"{name} holds values the layout forbids")
    if f"{keys.DATA_GROUP}/{keys.IMAGE_TWIN}" in arrays:
        names = [f"{keys.DATA_GROUP}/{key}" for key in _TWIN_CHECKED]
        for lo in range(0, n, keys.CHUNK_FRAMES):
            hi = min(lo + keys.CHUNK_FRAMES, n)
            try:
                values = {key: np.asarray(arrays[name][lo:hi]) for key, name in zip(_TWIN_CHECKED, names)}
            except Exception:  # an unreadable chunk, already named above
                continue
            wrong = _twin_disagreement(values)
            hit = np.zeros(e, dtype=bool)
            hit[np.unique(episode_of[lo:hi][wrong])] = True
            _flag(problems, bad, hit, "the twin arrays disagree (a twin frame differs off the marks, or a frame's "
                                      "mark and its facts do not match its pixels)")
    if bad.any():
        episodes = np.flatnonzero(bad).tolist()
        shown = ", ".join(map(str, episodes[:20])) + (f" and {len(episodes) - 20} more" if len(episodes) > 20 else "")
        reasons = "; ".join(f"{why}: episodes {', '.join(hits[:5])}{' ...' if len(hits) > 5 else ''}"
                            for why, hits in problems.items())
        raise DatasetError(f"{path}: {len(episodes)} corrupt episode(s): {shown} ({reasons})")
    return {"arrays": len(arrays), "chunks": chunks, "frames": n, "episodes": e}


def _broken(key: str, values: np.ndarray, lo: int, episode_of: np.ndarray, frame_of: np.ndarray,
            vocab: dict) -> np.ndarray:
    """(n,) which frames of one chunk of data/`key` (frames lo .. lo + n) break the layout's rules."""
    n = len(values)
    flat = values.reshape(n, -1)
    rule = _DATA_RULES.get(key)
    if rule == "binary":
        return ((flat != 0) & (flat != 1)).any(axis=1)
    if rule == "finite":
        wrong = ~np.isfinite(flat).all(axis=1)
        if key == keys.TIMESTAMP:  # 0 at an episode's first frame, rising after it
            first = frame_of[lo:lo + n] == 0
            wrong |= first & (values != 0)
            previous = np.concatenate([[np.nan], values[:-1]])
            wrong[1:] |= ~first[1:] & ~(values[1:] > previous[1:])
        return wrong
    if rule == "id":
        return (flat < keys.NO_MARK).any(axis=1)
    if isinstance(rule, tuple) and rule[0] == "values":
        return ~np.isin(values, rule[1])
    if isinstance(rule, tuple):
        names, lowest = rule
        return (values < lowest) | (values >= len(vocab[names]))
    if key == keys.EPISODE_INDEX:
        return values != episode_of[lo:lo + n]
    if key == keys.FRAME_INDEX:
        return values != frame_of[lo:lo + n]
    return np.zeros(n, dtype=bool)  # booleans: any value is one


def _twin_disagreement(v: dict[str, np.ndarray]) -> np.ndarray:
    """(n,) which frames of one chunk of the twin arrays (`_TWIN_CHECKED`) disagree: the twin frame differs
    from the frame where neither mark image sees a mark; the frame's mark is not among its pixels' marks
    (or is -1 while they see one); its facts say "no mark" where it is one, or the other way round."""
    n = len(v[keys.IMAGE])
    own, other = v[keys.MARK_IMAGE].reshape(n, -1), v[keys.MARK_IMAGE_TWIN].reshape(n, -1)  # (n, H*W)
    off_marks = (own < 0) & (other < 0)
    wrong = ((v[keys.IMAGE] != v[keys.IMAGE_TWIN]).reshape(n, -1) & off_marks).any(axis=1)
    mark = v[keys.MARK]
    none = mark == keys.NO_MARK
    wrong |= none != (own < 0).all(axis=1)
    wrong |= ~none & ~(own == mark[:, None]).any(axis=1)
    for key, empty in ((keys.MARK_ROLE, keys.NO_MARK), (keys.MARK_PAIR, keys.NO_MARK), (keys.MARK_SIDE, 0),
                       (keys.MARK_DELAY, keys.NO_MARK), (keys.MARK_ONSET, False)):
        wrong |= none & (v[key] != empty)
        if key != keys.MARK_ONSET:
            wrong |= ~none & (v[key] == empty)
    return wrong


def _flag(problems: dict, bad: np.ndarray, hit: np.ndarray, why: str) -> None:
    if hit.any():
        bad |= hit
        problems.setdefault(why, []).extend(str(i) for i in np.flatnonzero(hit).tolist())


# --- the command -----------------------------------------------------------------------------------
PROG = "linetracer-inspect"


@dataclass(frozen=True)
class InspectConfig:
    """Summarise a trajectory dataset."""

    path: tyro.conf.Positional[str]
    """The dataset directory (a zarr v3 store written by linetracer-collect), or its URL (s3://...)."""
    json: bool = False
    """Print the summary as JSON (for scripts) instead of a table."""
    verify: bool = False
    """First read every chunk and check its values; corrupt episodes are named and the exit status is 2."""
    hashes: bool = False
    """Add a hash of every array and of every episode's arrays (JSON keys "array_hashes", "episode_hashes"): two
    datasets of different fingerprints compare key by key and episode by episode."""
    against: str = ""
    """Another dataset: print where the two first part (the first episode, array and step that differ, and by
    how much), or that they hold the same data."""

    def __post_init__(self) -> None:
        if not str(self.path).strip():
            raise ValueError(f"InspectConfig.path must be a path, got {self.path!r}")


def run(cfg: InspectConfig) -> dict:
    from collect.dataset import open_dataset

    checked = verify(cfg.path) if cfg.verify else None
    ds = open_dataset(cfg.path)
    summary = summarize(ds)
    if checked is not None:
        summary["verified"] = checked
    if cfg.hashes:
        summary["array_hashes"] = ds.array_hashes()
        summary["episode_hashes"] = [ds.episode_hashes(i) for i in range(ds.num_episodes)]
    if cfg.against:
        summary["against"] = first_difference(ds, open_dataset(cfg.against))
    return summary


def first_difference(a: Dataset, b: Dataset) -> dict:
    """Where datasets `a` and `b` first part: the configs, the episode count, or the first episode (in order)
    whose arrays differ, with the first differing step and the largest difference of each differing array."""
    out: dict = {"other": str(b.path), "same_fingerprint": a.fingerprint() == b.fingerprint()}
    configs_a = [{k: v for k, v in r["config"].items() if k != "episodes"} for r in a.runs]
    configs_b = [{k: v for k, v in r["config"].items() if k != "episodes"} for r in b.runs]
    if configs_a != configs_b:
        out["configs_differ"] = True
    for i in range(min(a.num_episodes, b.num_episodes)):
        ea, eb = a.episode(i), b.episode(i)
        differing = {}
        for key in sorted(set(ea) | set(eb)):
            if key not in ea or key not in eb:
                differing[key] = {"missing_in": "this" if key not in ea else "other"}
                continue
            xa, xb = ea[key], eb[key]
            if xa.shape != xb.shape:
                differing[key] = {"shapes": [list(xa.shape), list(xb.shape)]}
            elif not np.array_equal(xa, xb, equal_nan=xa.dtype.kind == "f"):
                rows = (xa != xb).reshape(len(xa), -1).any(axis=1)
                delta = np.abs(xa.astype(np.float64) - xb.astype(np.float64))
                differing[key] = {"first_step": int(np.flatnonzero(rows)[0]), "steps": int(rows.sum()),
                                  "max_abs": float(np.nanmax(delta))}
        if differing:
            out["first_episode"] = i
            out["arrays"] = differing
            return out
    if a.num_episodes != b.num_episodes:
        out["episodes"] = [a.num_episodes, b.num_episodes]
    return out


def format_difference(d: dict) -> str:
    if "first_episode" not in d:
        tail = f"; episodes {d['episodes'][0]} vs {d['episodes'][1]}" if "episodes" in d else ""
        return f"against {d['other']}: the same episodes{tail}" + ("" if d["same_fingerprint"] else " (the run configs differ)")
    parts = []
    for key, v in d["arrays"].items():
        if "first_step" in v:
            parts.append(f"{key} from step {v['first_step']} ({v['steps']} steps, largest difference {v['max_abs']:.3g})")
        else:
            parts.append(f"{key} {v}")
    return f"against {d['other']}: episode {d['first_episode']} is the first to differ: " + "; ".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(PROG, InspectConfig, argv, _print_summary)


def _print_summary(cfg: InspectConfig) -> None:
    summary = run(cfg)
    print(json.dumps(summary, indent=2) if cfg.json else format_summary(summary))
    if "against" in summary and not cfg.json:
        print(format_difference(summary["against"]))
    if "verified" in summary and not cfg.json:
        v = summary["verified"]
        print(f"verified: {v['chunks']} chunks of {v['frames']} frames in {v['episodes']} episodes read, "
              "every value as the layout says")


if __name__ == "__main__":
    raise SystemExit(main())
