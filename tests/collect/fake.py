"""A fake episode recorder for storage tests: deterministic arrays from the task's seed, no physics."""

import numpy as np

from collect import keys
from collect.config import EpisodeTask
from collect.record import EpisodeRecord


def fake_record(task: EpisodeTask) -> EpisodeRecord:
    rng = np.random.default_rng(task.seed)
    # Some episodes "terminate" early, so episode lengths differ.
    n = task.steps if task.seed % 3 else max(1, task.steps // 2)
    lines = ("main", "loop_right") if task.variant == "junction" else ("main",)
    junctions = ("fork_right",) if task.variant == "junction" else ()
    data = {
        keys.IMAGE: rng.integers(0, 2, (n, *keys.IMAGE_SHAPE), dtype=np.uint8),
        keys.LINE_SENSORS: rng.integers(0, 2, (n, 3), dtype=np.uint8),
        keys.WHEEL_VELOCITY: rng.normal(size=(n, 2)).astype(np.float32),
        keys.POSE: rng.normal(size=(n, 3)),
        keys.ACTION: rng.normal(size=(n, 2)).astype(np.float32),
        keys.TIMESTAMP: np.arange(n) * 0.02,
        keys.LABEL_LINE: rng.integers(0, len(lines), n).astype(np.int16),
        keys.LABEL_JUNCTION: rng.integers(-1, len(junctions), n).astype(np.int16),
        keys.LABEL_AT_FORK: rng.random(n) < 0.1,
        keys.LABEL_BRANCH_CHOICE: rng.integers(0, 3, n).astype(np.int8),
        keys.LABEL_CROSS_TRACK: rng.normal(size=n).astype(np.float32),
        keys.LABEL_LINE_LOST: rng.random(n) < 0.05,
    }
    return EpisodeRecord(
        variant=task.variant, track=task.variant, seed=task.seed, track_seed=task.track_seed, data=data,
        line_names=lines, junction_names=junctions, laps=int(n > 50), lap_completed=n > 50,
        line_losses=int(data[keys.LABEL_LINE_LOST].sum()), episode_index=task.episode_index, run=task.run,
    )
