"""Dataset keys, array layout and vocabularies of a trajectory store, defined once, and `DatasetError`,
what every part of the package raises about a store (free of zarr, so recording workers import it cheaply).

Time-first arrays under `data/` hold every step of every episode, concatenated; `meta/` holds one
entry per episode. Step k of an episode pairs the frame i_k with the wheel command u_k executed
*after* i_k was captured (during (k, k+1]): a predictor learns i_{k+1} from (i_0..i_k, u_0..u_k).
"""

from __future__ import annotations

import numpy as np


class DatasetError(ValueError):
    """A dataset path that cannot be used: missing, corrupt, locked, or of another config.
    The message is one line that starts with the path."""


SCHEMA_VERSION = 1
FORMAT = "linetracer.trajectories"

DATA_GROUP = "data"
META_GROUP = "meta"

# --- per step: data/<key>, shape (N, ...) -------------------------------------------------------
IMAGE = "observation.image"
LINE_SENSORS = "observation.line_sensors"
WHEEL_VELOCITY = "observation.wheel_velocity"
POSE = "observation.pose"
ACTION = "action"
TIMESTAMP = "timestamp"
EPISODE_INDEX = "episode_index"
FRAME_INDEX = "frame_index"
LABEL_LINE = "label.line"
LABEL_JUNCTION = "label.junction"
LABEL_AT_FORK = "label.at_fork"
LABEL_BRANCH_CHOICE = "label.branch_choice"
LABEL_CROSS_TRACK = "label.cross_track_m"
LABEL_LINE_LOST = "label.line_lost"

# --- per episode: meta/<key>, shape (E,) ---------------------------------------------------------
EPISODE_ENDS = "episode_ends"
VARIANT = "variant"
SEED = "seed"
TRACK = "track"
TRACK_SEED = "track_seed"
LAP_COMPLETED = "lap_completed"
LAPS = "laps"
LINE_LOSSES = "line_losses"
RUN = "run"

# Camera frame size of the default `robot.CameraSpec`; the store records whatever the camera gave.
IMAGE_SHAPE = (8, 12)

# key -> (shape after the time axis, dtype)
DATA_SPECS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    IMAGE: (IMAGE_SHAPE, np.dtype(np.uint8)),
    LINE_SENSORS: ((3,), np.dtype(np.uint8)),
    WHEEL_VELOCITY: ((2,), np.dtype(np.float32)),
    POSE: ((3,), np.dtype(np.float64)),
    ACTION: ((2,), np.dtype(np.float32)),
    TIMESTAMP: ((), np.dtype(np.float64)),
    EPISODE_INDEX: ((), np.dtype(np.int64)),
    FRAME_INDEX: ((), np.dtype(np.int64)),
    LABEL_LINE: ((), np.dtype(np.int16)),
    LABEL_JUNCTION: ((), np.dtype(np.int16)),
    LABEL_AT_FORK: ((), np.dtype(np.bool_)),
    LABEL_BRANCH_CHOICE: ((), np.dtype(np.int8)),
    LABEL_CROSS_TRACK: ((), np.dtype(np.float32)),
    LABEL_LINE_LOST: ((), np.dtype(np.bool_)),
}

# meta/episode_ends is written last: it is not part of this table of per-episode attributes.
META_SPECS: dict[str, np.dtype] = {
    VARIANT: np.dtype(np.int16),
    SEED: np.dtype(np.int64),
    TRACK: np.dtype(np.int16),
    TRACK_SEED: np.dtype(np.int64),
    LAP_COMPLETED: np.dtype(np.bool_),
    LAPS: np.dtype(np.int32),
    LINE_LOSSES: np.dtype(np.int32),
    RUN: np.dtype(np.int16),
}

# --- per episode, what its track draws: meta/<key>, shape (E,) ------------------------------------
# Computed from the episode's track (see `collect.config.track_facts`), for every variant. Stores
# written before these keys existed lack the arrays: readers skip them, a writer adds them with
# TRACK_FACT_UNKNOWN for the episodes already there.
LINE_WIDTH = "line_width_m"  # painted width of the main line
DASH_ON = "dash_on_m"  # painted length of a dash of the main line, 0 for a solid line
DASH_OFF = "dash_off_m"  # gap between dashes of the main line, 0 for a solid line
MIN_RADIUS = "min_radius_m"  # tightest turn of the main line (circumradius of consecutive vertices)
FORKS = "forks"  # junctions of kind "fork"
CROSSINGS = "crossings"  # junctions of kind "cross"

TRACK_FACT_SPECS: dict[str, np.dtype] = {
    LINE_WIDTH: np.dtype(np.float64),
    DASH_ON: np.dtype(np.float64),
    DASH_OFF: np.dtype(np.float64),
    MIN_RADIUS: np.dtype(np.float64),
    FORKS: np.dtype(np.int32),
    CROSSINGS: np.dtype(np.int32),
}
TRACK_FACT_UNKNOWN = {LINE_WIDTH: np.nan, DASH_ON: np.nan, DASH_OFF: np.nan, MIN_RADIUS: np.nan, FORKS: -1, CROSSINGS: -1}

# --- twin drives of the cue-delay task (robot/cue.py): data/<key> and meta/<key> -------------------
# Present exactly in a store that records twins (`collect.twins.wants_twins`: a run of it lists the
# cue_delay variant); a store without them reads, fingerprints and trains as before they existed. Every
# episode of such a store has them: one without marks stores its own frame as its twin and no marks.
# The twin of a drive is the same poses (and actions) read through the track with every mark on the
# other side of its line; the per-frame mark facts below describe the drive's frame (`robot.view.MarkFacts`).
IMAGE_TWIN = "observation.image_twin"  # the twin's camera frame
MARK_IMAGE = "label.mark_image"  # the mark (index in the episode's track.marks) each pixel sees, -1 none
MARK_IMAGE_TWIN = "label.mark_image_twin"  # the same in the twin's frame
MARK = "label.mark"  # the frame's mark: of those in view, the one that appeared last; -1 none
MARK_ROLE = "label.mark_role"  # its role's index in robot.marks.MARK_ROLES (0 cue, 1 probe), -1 none
MARK_PAIR = "label.mark_pair"  # its cue -> probe pair, -1 none
MARK_SIDE = "label.mark_side"  # its side in the drive (+1 left, -1 right; the twin's is the other), 0 none
MARK_DELAY = "label.mark_delay_steps"  # its pair's nominal delay in control steps, -1 none
MARK_ONSET = "label.mark_onset"  # the frame's mark appears here (was not in view the frame before)
CUE_SIDES = "cue_sides"  # per episode: bit k set when pair k's cue is on the left; -1 no pairs

TWIN_DATA_SPECS: dict[str, tuple[tuple[int, ...], np.dtype]] = {
    IMAGE_TWIN: (IMAGE_SHAPE, np.dtype(np.uint8)),
    MARK_IMAGE: (IMAGE_SHAPE, np.dtype(np.int16)),
    MARK_IMAGE_TWIN: (IMAGE_SHAPE, np.dtype(np.int16)),
    MARK: ((), np.dtype(np.int16)),
    MARK_ROLE: ((), np.dtype(np.int8)),
    MARK_PAIR: ((), np.dtype(np.int16)),
    MARK_SIDE: ((), np.dtype(np.int8)),
    MARK_DELAY: ((), np.dtype(np.int16)),
    MARK_ONSET: ((), np.dtype(np.bool_)),
}
TWIN_META_SPECS: dict[str, np.dtype] = {CUE_SIDES: np.dtype(np.int64)}
NO_MARK = -1
NO_CUE_SIDES = -1

# Vocabularies in root attrs["vocab"]: an index array stores positions in these lists. They only
# ever grow, so an index written once keeps its meaning.
# A new store's variant and track vocabularies start with these names (the built-in tracks of schema 1);
# later names (procedural, .json variants) are appended when first recorded. Fixed here rather than taken
# from robot.TRACK_NAMES so that a dataset of the same config keeps its vocabularies, and its fingerprint.
INITIAL_TRACK_VOCAB = ("base", "variant1", "variant2", "variant3", "junction", "random")
VOCAB_VARIANT = "variant"  # meta/variant
VOCAB_TRACK = "track"  # meta/track
VOCAB_LINE = "line"  # data/label.line
VOCAB_JUNCTION = "junction"  # data/label.junction (-1: not at a junction)
VOCAB_BRANCH = "branch"  # data/label.branch_choice
NO_JUNCTION = -1

# Chunking along time: small enough that appending an episode rewrites little, large enough that a
# million-frame store stays a few hundred files per array.
CHUNK_FRAMES = 2048
CHUNK_EPISODES = 1024
# While writing, arrays grow by these blocks (rewriting their metadata only then) and are trimmed to
# the commit when the writer closes; the commit record, not an array's shape, says what is valid.
GROW_FRAMES = 8 * CHUNK_FRAMES
GROW_EPISODES = CHUNK_EPISODES

ALIGNMENT = (
    "Step k holds the frame observation.image[k] (i_k), the sensors and pose measured with it, and the "
    "wheel velocity command action[k] (u_k, rad/s, left/right, after clipping) executed after i_k was "
    "captured, during (k, k+1]. The predictor learns i_{k+1} from (i_0..i_k, u_0..u_k); the last "
    "action of an episode has no recorded successor frame."
)
