"""`EpisodeRecord`: one recorded episode in memory, what a worker sends back and the writer appends."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from collect import keys

# Keys a recorder fills; the writer adds data/episode_index and data/frame_index itself.
RECORDED_KEYS = tuple(k for k in keys.DATA_SPECS if k not in (keys.EPISODE_INDEX, keys.FRAME_INDEX))


@dataclass
class EpisodeRecord:
    """Arrays of one episode, (T, ...) each, plus the episode's facts.

    `data[LABEL_LINE]` indexes `line_names` and `data[LABEL_JUNCTION]` indexes `junction_names`
    (-1: no junction), both the episode's own track's names; the writer maps them to the dataset's
    vocabularies. `data[LABEL_BRANCH_CHOICE]` indexes `robot.BRANCHES`.
    """

    variant: str
    track: str
    seed: int
    track_seed: int
    data: dict[str, np.ndarray]
    line_names: tuple[str, ...]
    junction_names: tuple[str, ...] = ()
    laps: int = 0
    lap_completed: bool = False
    line_losses: int = 0
    # Position in the collection plan; the writer checks it against the next index to commit.
    episode_index: int = -1
    run: int = 0
    # What the episode's track draws, by `keys.TRACK_FACT_SPECS` key (see `collect.tracks.track_facts`);
    # a key left out is stored as unknown (`keys.TRACK_FACT_UNKNOWN`).
    track_facts: dict[str, float | int] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.data[keys.IMAGE]))

    def validate(self) -> None:
        """Raise ValueError unless every recorded array is present with the layout's shape and dtype."""
        n = len(self)
        if n < 1:
            raise ValueError(f"episode {self.episode_index}: has no steps")
        for key in RECORDED_KEYS:
            if key not in self.data:
                raise ValueError(f"episode {self.episode_index}: missing array {key!r}")
            tail, dtype = keys.DATA_SPECS[key]
            arr = self.data[key]
            if arr.shape != (n, *tail) or arr.dtype != dtype:
                raise ValueError(
                    f"episode {self.episode_index}: {key} is {arr.dtype}{arr.shape}, expected {dtype}{(n, *tail)}"
                )
