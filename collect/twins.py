"""Twin drives of the cue-delay task (robot/cue.py) in a dataset: what a recorder stores of a drive, and
what a reader lists of it.

A cue-delay drive and its twin (`robot.cue.twin`: every mark on the other side of its line) have the
same poses and actions, because the controller never reacts to marks; the twin's frames are the drive's
poses read through the twin's floor (`robot.view.FloorView`). So a recorder drives once and renders the
twin from the recorded poses (`drive_twins`), after checking that the drive's own floor, read at the same
poses, gives the recorded frames to the bit: the twins are then exact.

A store records twins when a run of it lists the `cue_delay` variant (`wants_twins`), and then for every
episode: one without marks stores its own frame as its twin and no marks (`no_twins`), so variants mix.
The keys are `collect.keys.TWIN_DATA_SPECS` and `TWIN_META_SPECS`.

Reading: `probe_events` lists an episode's probe onsets, the events the twin-drive memory measure
(report/memory.py) scores; `twin_arrays` stacks episodes and their events into the (E, T, ...) arrays its
`TwinEpisodes` takes. Numpy only here (collect may not import report): report wraps them.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from collect import keys

if TYPE_CHECKING:  # workers import this module for drive_twins, and need neither the reader nor zarr
    from collect.dataset import Dataset
    from robot import SimConfig, Track

TWIN_VARIANT = "cue_delay"
_PROBE = 1  # robot.marks.MARK_ROLES.index("probe")
_CUE = 0


def wants_twins(variants: Iterable[str]) -> bool:
    """Whether a run of these variants needs a store that records twins."""
    return TWIN_VARIANT in tuple(variants)


# --- recording ------------------------------------------------------------------------------------
class TwinMismatch(RuntimeError):
    """The drive's floor, read at the recorded poses, does not give the recorded frames: a twin rendered
    from those poses would not be the drive's twin."""


def drive_twins(track: Track, poses: np.ndarray, images: np.ndarray, sim_config: SimConfig) -> dict[str, np.ndarray]:
    """The twin arrays (`keys.TWIN_DATA_SPECS`, (T, ...) each) of a drive on `track` through `poses` (T, 3)
    that recorded `images` (T, H, W); `TwinMismatch` when the drive's floor read at `poses` is not `images`."""
    from robot.cue import twin
    from robot.view import FloorView, mark_facts

    own = FloorView(track, sim_config)
    rendered = own.camera_frames(poses)  # (T, H, W)
    if not np.array_equal(rendered, images):
        bad = np.flatnonzero((rendered != images).reshape(len(images), -1).any(axis=1))
        raise TwinMismatch(f"track {track.name!r}: the floor read at the recorded poses differs from the recorded "
                           f"frames at {len(bad)} of {len(images)} frames (first {int(bad[0])})")
    other = FloorView(twin(track), sim_config)
    facts = mark_facts(own, poses)
    out = {
        keys.IMAGE_TWIN: other.camera_frames(poses),
        keys.MARK_IMAGE: facts.images,
        keys.MARK_IMAGE_TWIN: other.mark_images(poses),
        keys.MARK: facts.mark,
        keys.MARK_ROLE: facts.role,
        keys.MARK_PAIR: facts.pair,
        keys.MARK_SIDE: facts.side,
        keys.MARK_DELAY: facts.delay_steps,
        keys.MARK_ONSET: facts.onset,
    }
    return {key: np.ascontiguousarray(value, dtype=keys.TWIN_DATA_SPECS[key][1]) for key, value in out.items()}


def no_twins(images: np.ndarray) -> dict[str, np.ndarray]:
    """The twin arrays of a drive without marks: its own frames (T, H, W) as the twin's, no mark anywhere."""
    n = len(images)
    fill = {keys.MARK_SIDE: 0, keys.MARK_ONSET: False}
    out = {keys.IMAGE_TWIN: np.ascontiguousarray(images, dtype=np.uint8)}
    for key, (tail, dtype) in keys.TWIN_DATA_SPECS.items():
        if key != keys.IMAGE_TWIN:
            out[key] = np.full((n, *tail), fill.get(key, keys.NO_MARK), dtype=dtype)
    return out


def cue_side_mask(track: Track) -> int:
    """`keys.CUE_SIDES` of a track: bit k set when pair k's cue is on the left; NO_CUE_SIDES without pairs."""
    cues = {m.pair: m.side for m in track.marks if m.role == "cue"}
    if not cues:
        return keys.NO_CUE_SIDES
    if max(cues) >= 62:
        raise ValueError(f"track {track.name!r}: pair {max(cues)} does not fit a {keys.CUE_SIDES} bit mask")
    return sum(1 << pair for pair, side in cues.items() if side > 0)


def cue_sides(mask: int, pairs: int) -> tuple[int, ...]:
    """The cue sides (+1 left, -1 right) of pairs 0..pairs-1 from a `keys.CUE_SIDES` mask (as
    `robot.cue.cue_sides` gives them); () for NO_CUE_SIDES."""
    if mask < 0:
        return ()
    return tuple(1 if mask >> k & 1 else -1 for k in range(pairs))


# --- reading --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProbeEvent:
    """One probe's appearance in a drive and its twin. Its first five fields are those of
    report.memory.Event."""

    episode: int
    """The episode (in `Dataset.probe_events`: the dataset's; in `TwinArrays.events`: the row)."""
    onset: int
    """The frame the probe appears in, in the drive or its twin (the first where either sees it; >= 1)."""
    mark: int
    """The probe's mark id (its pixels in the mark images)."""
    delay_steps: int
    """Its pair's nominal delay D in control steps."""
    cue_onset: int
    """The frame its pair's cue last came into view before it (in the drive or its twin), -1 if not seen."""
    measured_delay_steps: int
    """onset - cue_onset, -1 if the cue was not seen."""


def probe_events(episode: dict[str, np.ndarray], index: int = 0) -> list[ProbeEvent]:
    """The probe onsets of one episode's arrays (`Dataset.episode(i)`, twin keys included), in order,
    labelled `index`. An appearance already under way at frame 0 is not an onset; each appearance of a
    probe on a later lap is one. A probe's facts come from the frames where it is the drive's frame's mark
    (at its onset at least, in the drive); one that only the twin saw (a frame before the episode ended)
    is left out."""
    own, other = episode[keys.MARK_IMAGE], episode[keys.MARK_IMAGE_TWIN]
    t_count = len(own)
    if not t_count:
        return []
    marks = episode[keys.MARK]
    seen = marks >= 0
    ids = np.unique(marks[seen])
    # Each mark's role, pair and delay, from the frames where it is the frame's mark.
    first = {int(m): int(np.argmax(marks == m)) for m in ids}
    role = {m: int(episode[keys.MARK_ROLE][k]) for m, k in first.items()}
    pair = {m: int(episode[keys.MARK_PAIR][k]) for m, k in first.items()}
    delay = {m: int(episode[keys.MARK_DELAY][k]) for m, k in first.items()}
    m_count = int(max(own.max(), other.max())) + 1
    if m_count < 1:
        return []
    # Which marks each frame sees in either drive: pixel ids counted per (frame, mark), over the frames that
    # see any (a fifth of a cue drive's); id -1 counts for none.
    both = np.concatenate([own.reshape(t_count, -1), other.reshape(t_count, -1)], axis=1)  # (T, 2 H W)
    rows = np.flatnonzero((both >= 0).any(axis=1))
    cells = np.arange(len(rows))[:, None] * (m_count + 1) + both[rows].astype(np.int64) + 1
    counts = np.bincount(cells.ravel(), minlength=len(rows) * (m_count + 1)).reshape(len(rows), m_count + 1)
    in_view = np.zeros((t_count, m_count), dtype=bool)  # (T, M)
    in_view[rows] = counts[:, 1:] > 0

    def onsets(m: int) -> np.ndarray:
        """The frames where mark m comes into view in either drive (not frame 0)."""
        return np.flatnonzero(in_view[1:, m] & ~in_view[:-1, m]) + 1

    cue_of = {pair[m]: m for m in role if role[m] == _CUE}
    cue_starts = {p: onsets(m) for p, m in cue_of.items()}
    events = []
    for m in (m for m in role if role[m] == _PROBE):
        starts = cue_starts.get(pair[m], np.zeros(0, np.int64))
        for onset in onsets(m).tolist():
            earlier = starts[starts < onset]
            cue = int(earlier[-1]) if len(earlier) else -1
            events.append(ProbeEvent(index, int(onset), m, delay[m], cue, onset - cue if cue >= 0 else -1))
    return sorted(events, key=lambda e: (e.onset, e.mark))


@dataclass
class TwinArrays:
    """Episodes and their twins as (E, T, ...) arrays, cut to a common length T, and their probe onsets:
    the fields of report.memory.TwinEpisodes, with `events[j].episode` the row and `episodes` the rows'
    dataset episodes."""

    episodes: np.ndarray  # (E,) int64: the dataset's episode of each row
    frames: np.ndarray  # (E, T, H, W) uint8 {0, 1}
    twin_frames: np.ndarray  # (E, T, H, W) uint8
    actions: np.ndarray  # (E, T, 2) float32, rad/s
    marks: np.ndarray  # (E, T, H, W) int16: the mark each pixel of the drive's frame sees, -1 none
    twin_marks: np.ndarray  # (E, T, H, W) int16: the same in the twin's
    events: list[ProbeEvent]


def twin_arrays(ds: Dataset, episode_ids: Sequence[int] | np.ndarray | None = None,
                length: int | None = None) -> TwinArrays:
    """`TwinArrays` of `episode_ids` (default: every episode with a probe event) of a store with twins,
    each cut to its first `length` frames (default: the shortest episode's length); onsets past the cut
    are left out. ValueError for a store without twins or an episode shorter than `length`."""
    if not ds.has_twins:
        raise ValueError(f"{ds.path}: records no twins (no run of it lists the {TWIN_VARIANT} variant)")
    events_of = {}
    if episode_ids is None:
        for e in range(ds.num_episodes):
            found = ds.probe_events(e)
            if found:
                events_of[e] = found
        ids = np.array(sorted(events_of), dtype=np.int64)
    else:
        ids = np.asarray(episode_ids, dtype=np.int64).reshape(-1)
    if not len(ids):
        raise ValueError(f"{ds.path}: no episodes to stack (none has a probe event)")
    lengths = ds.episode_lengths[ids]
    t = int(lengths.min()) if length is None else int(length)
    if t < 1 or t > lengths.min():
        raise ValueError(f"twin_arrays: length {t} must be in 1..{int(lengths.min())} (the shortest episode's)")
    rows = ds.episode_starts[ids][:, None] + np.arange(t)  # (E, T) global frame of each row's step
    d = ds.data
    events = []
    for row, e in enumerate(ids.tolist()):
        found = events_of[e] if e in events_of else ds.probe_events(e)
        events += [ProbeEvent(row, ev.onset, ev.mark, ev.delay_steps, ev.cue_onset, ev.measured_delay_steps)
                   for ev in found if ev.onset < t]
    return TwinArrays(episodes=ids, frames=d[keys.IMAGE][rows], twin_frames=d[keys.IMAGE_TWIN][rows],
                      actions=d[keys.ACTION][rows], marks=d[keys.MARK_IMAGE][rows],
                      twin_marks=d[keys.MARK_IMAGE_TWIN][rows], events=events)


def events_per_delay(events: Iterable[ProbeEvent]) -> dict[int, int]:
    """How many events of each nominal delay, shortest first."""
    counts: dict[int, int] = {}
    for e in events:
        counts[e.delay_steps] = counts.get(e.delay_steps, 0) + 1
    return dict(sorted(counts.items()))
