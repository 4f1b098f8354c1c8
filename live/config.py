"""`LiveConfig`: what `linetracer-run` does (its fields are the command's flags), and `LiveError`."""

from __future__ import annotations

import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from train.scoring import ROLLOUT_FEEDS
from robot.tracks import check_track_spec
from commandline import RerunFlag

# 1 s. With --compensate a delay of K costs K model steps per control step; the delayed controller loses
# the line from K = 15 on (linetracer-bench live delay), so longer delays only measure its failure.
MAX_SENSOR_DELAY = 50


class LiveError(ValueError):
    """Bad input to the live loop (a flag, a missing checkpoint, a policy that cannot be loaded): one line."""


@dataclass(frozen=True)
class LiveConfig:
    """Drive the line tracer with a predictor running online: at every 0.02 s step the model gets the frame
    just captured and the wheel command executed after it, predicts the next frame, and is scored when that
    frame arrives. Writes DIR/live.rrd (Rerun, with a layout) and DIR/metrics.json.

    Side-by-side runs: `--baselines CKPT ...` scores more checkpoints online on the same frames (they do not
    steer and are not drawn); for side-by-side Rerun views run the command once per model into different
    --out directories and open the .rrd files together.
    """

    out: Path = Path("runs/live")
    """Output directory: live.rrd, metrics.json (and episode.npz with --record)."""
    checkpoint: Path | None = None
    """Checkpoint (RUN_DIR or RUN_DIR/checkpoint.pt) of the model that runs online; default: the shipped
    model (assets/model/checkpoint.pt)."""
    model: str = ""
    """copy_last: run the copy-last-frame baseline, no checkpoint needed. With --checkpoint, empty or the
    checkpoint's model name (a guard against running the wrong file)."""
    baselines: tuple[Path, ...] = ()
    """More checkpoints scored online on the same frames and commands, side by side in metrics.json."""
    track: str = "base"
    """Built-in track (base, variant1, variant2, variant3, junction, random, procedural) or a .json track file."""
    track_seed: int = 0
    """Seed of the `random` and `procedural` tracks."""
    steps: int = 3000
    """Control steps of 0.02 s (3000 = 60 s, more than a lap of base); with --laps, the most steps."""
    laps: int = 0
    """Stop once this many laps are completed (0: drive --steps steps)."""
    seed: int = 0
    """Seed of the env reset and of the controller's branch choices (and exploration noise)."""
    explore: bool = False
    """The controller's exploration noise, as in the training data (off: plain line following)."""
    policy: str = ""
    """A Gymnasium policy instead of the controller: module:callable, where callable(env) returns
    policy(obs) -> action in [-1, 1]^2 (e.g. envs.line_tracer:ControllerPolicy)."""
    sensor_delay: int = 0
    """K: the policy sees the camera frame, line sensors and wheel velocities of K steps ago."""
    compensate: bool = False
    """With --sensor-delay K: the policy steers from the model's K-step open-loop prediction of the current
    frame (binarised at 0.5) instead of the delayed frame."""
    rollout_feed: str = "binary"
    """What the open-loop rollout feeds back as the next frame: binary (binarised at 0.5, like the frames
    the model was trained on) or soft (probabilities, which blur over a long rollout: measured K-step frame
    error 0.033 soft vs 0.019 binary at K = 10 on base, with a 2000-step mtafa)."""
    lost_line_timeout_s: float = 1.0
    """The run ends once the line has been out of sight this long (the env's termination)."""
    rerun: RerunFlag = "file"
    """Rerun sink: file (DIR/live.rrd), file PATH, spawn, connect [ADDR], none; spawn and connect also
    write DIR/live.rrd."""
    representation_every: int = 100
    """Log each layer's GU representations every this many steps (0: never); each costs 1-2 ms."""
    gui: bool = False
    """Open PyBullet's window with the car and the predicted pixels on the floor (needs a display)."""
    realtime: bool = False
    """Pace the loop at wall-clock speed (one step per 0.02 s)."""
    record: bool = False
    """Also write DIR/episode.npz: the frames, commands and poses the loop saw (dataset key names)."""
    threads: int = 1
    """torch CPU threads (1: the model shares one core with the simulator)."""
    jit: bool = True
    """Run the model's step compiled: MT-AFA-PredNet's C step (see --native), else a TorchScript trace (about
    2x eager at batch 1); each is checked against eager steps first, and eager is used if they disagree."""
    native: bool = True
    """With --jit, MT-AFA-PredNet's step in C (model/native.c, built once with the system's C compiler;
    a fifth of the trace's time a step); without a compiler, or with --no-native, the trace."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        """One-line `LiveError`s naming the flag."""
        if self.steps < 1:
            raise LiveError(f"--steps must be >= 1, got {self.steps}")
        for name in ("laps", "track_seed", "representation_every"):
            if getattr(self, name) < 0:
                raise LiveError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.sensor_delay <= MAX_SENSOR_DELAY:
            raise LiveError(f"--sensor-delay must be in [0, {MAX_SENSOR_DELAY}] steps, got {self.sensor_delay}")
        if self.compensate and self.sensor_delay == 0:
            raise LiveError("--compensate needs --sensor-delay K >= 1 (there is no delay to compensate)")
        if self.rollout_feed not in ROLLOUT_FEEDS:
            raise LiveError(f"--rollout-feed must be one of {', '.join(ROLLOUT_FEEDS)}, got {self.rollout_feed!r}")
        if not self.lost_line_timeout_s > 0:
            raise LiveError(f"--lost-line-timeout-s must be positive, got {self.lost_line_timeout_s}")
        if self.threads < 1:
            raise LiveError(f"--threads must be >= 1, got {self.threads}")
        try:
            track = check_track_spec(self.track)
        except ValueError as err:
            raise LiveError(f"--track: {err}") from None
        if isinstance(track, Path) and not track.is_file():
            raise LiveError(f"--track {track}: no such file")
        if self.policy and ":" not in self.policy:
            raise LiveError(f"--policy must be module:callable, got {self.policy!r}")
        if self.checkpoint is None and self.model not in ("", "copy_last"):
            raise LiveError(f"--model {self.model} needs --checkpoint (only copy_last has no weights)")
        if self.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            # PyBullet ends the whole process when its GUI finds no X server: refuse first.
            raise LiveError("--gui opens PyBullet's window, which needs a display (DISPLAY is unset)")

    def to_dict(self) -> dict:
        return {k: [str(v) for v in value] if isinstance(value, tuple) else
                (str(value) if isinstance(value, Path) else value) for k, value in asdict(self).items()}
