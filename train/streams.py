"""Batches that walk through whole episodes: each batch row is a stream that reads its episode in
consecutive chunks of `length` frames, so the model's state can be carried from one chunk to the next
(truncated backpropagation through time), as the model runs in evaluation and in the live loop.

Consecutive chunks share one frame: chunk c covers frames [p, p + length) and chunk c + 1 starts at
p + length - 1. The model's `forward` returns the state whose prediction is of its chunk's last frame,
which is then the next chunk's first frame: scored once, and every step of the episode is an update.
When a stream's episode has no room for another chunk, it restarts at frame 0 of a freshly drawn episode
with the zero state (`restart`); the episode's last frames that do not fill a chunk are not trained on.

The streams start at random chunk offsets of their first episodes, so that the rows of a batch do not
all sit at the same time within their episodes (every episode has the same length here); a stream that
starts mid-episode starts from the zero state, once per stream and run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from collect import keys
from collect.dataset import Dataset


@dataclass
class StreamState:
    """Where every stream is: its episode and the first frame of its next chunk. JSON-able via `to_dict`."""

    episodes: np.ndarray  # (B,) int64 dataset episode ids
    positions: np.ndarray  # (B,) int64 frame within the episode

    def to_dict(self) -> dict:
        return {"episodes": self.episodes.tolist(), "positions": self.positions.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> StreamState:
        return cls(np.asarray(data["episodes"], dtype=np.int64), np.asarray(data["positions"], dtype=np.int64))


class EpisodeStreams:
    """`batch` streams over the episodes `episode_ids` of `dataset`, drawing episodes with `rng`."""

    def __init__(self, dataset: Dataset, episode_ids: np.ndarray, length: int, batch: int,
                 rng: np.random.Generator, state: StreamState | None = None, stride: int | None = None) -> None:
        lengths = dataset.episode_lengths[np.asarray(episode_ids, dtype=np.int64)]
        usable = np.asarray(episode_ids, dtype=np.int64)[lengths >= length]
        if not len(usable):
            raise ValueError(f"--window {length} is longer than every training episode of {dataset.path}")
        self.dataset, self.episode_ids, self.length, self.batch, self.rng = dataset, usable, length, batch, rng
        # The next chunk starts at this chunk's last frame (default), or earlier (`stride`: with open-loop
        # frames at a chunk's end, at the last teacher-forced frame).
        self.stride = length - 1 if stride is None else stride
        if not 1 <= self.stride <= length - 1:
            raise ValueError(f"stride must be in [1, {length - 1}], got {self.stride}")
        if state is None:
            episodes = rng.choice(usable, size=batch)
            chunks = (dataset.episode_lengths[episodes] - 1) // self.stride  # chunks that fit each episode
            positions = rng.integers(0, np.maximum(chunks, 1)) * self.stride
            state = StreamState(episodes.astype(np.int64), positions.astype(np.int64))
        self.state = state
        self.last_rows: np.ndarray | None = None
        """(B, T) the dataset rows of the chunk `next` returned last."""

    def onset_pixels(self) -> np.ndarray:
        """(B, T, H, W) bool for the chunk `next` returned last: the pixels of the mark that enters the
        camera's view at each frame (keys.MARK_ONSET, keys.MARK, keys.MARK_IMAGE), False where none does.
        KeyError in a store without marks."""
        rows, data = self.last_rows, self.dataset.data
        if rows is None:
            raise RuntimeError("onset_pixels before the first next()")
        mark = data[keys.MARK][rows].astype(np.int16)  # (B, T)
        entering = data[keys.MARK_ONSET][rows] & (mark != keys.NO_MARK)
        return entering[..., None, None] & (data[keys.MARK_IMAGE][rows] == mark[..., None, None])

    def next(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames (B, T, H, W) uint8, actions (B, T, A) float32, restart (B,) bool): the next chunk of every
        stream; `restart` marks the streams whose chunk starts an episode (their state must be zeroed)."""
        st = self.state
        restart = st.positions == 0
        rows = (self.dataset.episode_starts[st.episodes] + st.positions)[:, None] + np.arange(self.length)  # (B, T)
        self.last_rows = rows
        frames = self.dataset.data[keys.IMAGE][rows]
        actions = self.dataset.data[keys.ACTION][rows]
        positions = st.positions + self.stride
        done = positions + self.length > self.dataset.episode_lengths[st.episodes]
        episodes = st.episodes.copy()
        if done.any():
            episodes[done] = self.rng.choice(self.episode_ids, size=int(done.sum()))
            positions[done] = 0
        self.state = StreamState(episodes, positions)
        return frames, actions, restart
