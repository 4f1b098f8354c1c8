"""`TrainConfig`: everything `linetracer-train` needs, saved into every checkpoint."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from commandline import RerunFlag, rerun_words

# Fields that may change between a run and its `--resume` without changing what is computed.
RESUMABLE_FIELDS = ("steps", "resume", "rerun", "progress", "device")


@dataclass(frozen=True)
class TrainConfig:
    """Train MT-AFA-PredNet (or a baseline) on a dataset from `linetracer-collect`."""

    data: str
    """Dataset (zarr store) written by linetracer-collect: a path, or an fsspec URL (s3://..., gs://...)."""
    out: Path
    """Run directory: checkpoint.pt, train.rrd, metrics.json land here."""
    steps: int = 3000
    """Optimizer steps (one batch each): about 5 minutes of one CPU core for MT-AFA-PredNet."""
    seed: int = 0
    """Seed of the initial weights, the validation split and the batch sampling."""
    model: str = "mtafa"
    """mtafa, mtafa_noaction (N = 3, units mixed equally: the capacity-matched control), prednet (no action,
    N = 1), convlstm_action (one action-conditioned ConvLSTM layer of similar size), lstm, lstm_action or
    copy_last."""
    preset: str = "table1"
    """Model preset: table1 (tau 1.0/1.1/1.3, the paper's Table 1), figures (1.0/1.3/2.0), tau1 (all 1), wide
    (table1 with twice the channels), two_layer (section 4.2's 2-layer network, tau 1.0/1.3)."""
    units: int = 0
    """Override of the generative units per layer, N (Eq 4-5: the ConvLSTMs the action's attention mixes) for
    mtafa and mtafa_noaction; 0: the preset's (3, Table 1)."""
    head: str = ""
    """Output head override: direct or residual (empty: the preset's, direct)."""
    pixel_loss: str = ""
    """Frame-layer loss override: squared (the next-frame MSE), absolute (PredNet's L1) or cross_entropy (the
    pixels' binary cross-entropy; needs --head residual); empty: the preset's, squared."""
    upper_targets: str = ""
    """Override of how upper layers' loss terms treat their targets: detached (the default, see
    model/config.py detach_targets) or trained (PredNet's loss, whose gradient reaches the target
    convolution); empty: the preset's."""
    target_bias: str = ""
    """Override: with (the target convolutions of Eq 6 have a bias) or without (the default, model/config.py
    target_bias); empty: the preset's."""
    unit_norm_targets: str = ""
    """Override: on (the target convolutions' filters at unit norm, the default, model/config.py
    unit_norm_targets) or off; empty: the preset's."""
    batch: int = 32
    """Sequences (streams or windows) per batch. 32 reached a validation error soonest in CPU time on the
    recipe's data (assets/model/RECIPE.md, runs 16-21): at equal frames as good as 16 (0.00870 both after
    1.5 M frames) at 1.4x the frames per second of model/fused.py; 64 runs another 1.2x faster but levels
    off higher (0.00877-0.00894 after 2-3 M frames)."""
    window: int = 12
    """Frames per chunk (--sampling streams: consecutive chunks of an episode share one frame) or per
    independent window (--sampling windows, whose first frame is never scored)."""
    open_loop: int = 0
    """The last this many frames of every chunk (or window) are predicted open loop: the model is fed its own
    prediction instead of the camera frame (soft, with the gradient through it) and scored on the true frames,
    so that it learns to roll out (the live loop's delay compensation, linetracer-eval's rollouts). The state
    carried to the next chunk is the one before the open-loop part, and the next chunk starts there."""
    onset_weight: float = 0.0
    """Extra weight of the pixels of a mark (robot/cue.py's cue-delay task) in the frame where it enters the
    camera's view, from the dataset's labels: the loss adds onset_weight x the squared pixel error on those
    pixels, averaged over every scored pixel like the frame MSE (so 100 makes an onset pixel weigh 101
    ordinary ones). A departure from the paper's loss for the title-claim experiment (issue 19): a probe's
    onset is the one frame where remembering its cue pays, its pixels 0.01% of all. 0: off (the paper's
    loss); needs --sampling streams and a store with marks."""
    sampling: str = "streams"
    """streams: every batch row walks through an episode in consecutive chunks with the model's state carried
    between them (truncated backpropagation through time; the zero state only at an episode start), as the
    model runs in evaluation and online; windows: independent random windows, each from the zero state.
    The runs behind the default are in assets/model/RECIPE.md."""
    lr: float = 1.4e-2
    """Adam learning rate (the peak, with --lr-schedule cosine): 1e-2 at batch 16 scaled by the square root of
    the batch (RECIPE.md: at batch 64, 2e-2 and 1e-2 ended within noise, 3e-2 worse)."""
    lr_schedule: str = "cosine"
    """cosine: the learning rate falls from --lr to a tenth of it along a half cosine over --steps (the
    schedule follows --steps, also when a resumed run grows it); constant: --lr throughout."""
    grad_clip: float = 1.0
    """Clip the gradient norm to this (0: off)."""
    val_fraction: float = 0.2
    """Fraction of episodes (or variants, with --split variant) held out for validation and evaluation."""
    split: str = "episode"
    """episode: hold out random episodes of every variant; variant: hold out whole variants."""
    val_variants: tuple[str, ...] = ()
    """With --split variant: the variants to hold out (empty: drawn from the seed)."""
    eval_every: int = 250
    """Steps between validation losses and checkpoints."""
    log_every: int = 500
    """Steps between validation sequences logged to Rerun with the model's internals (0: none)."""
    rerun: RerunFlag = "file"
    """Rerun sink: file (RUN_DIR/train.rrd), spawn (open a viewer), 'connect ADDR', or none."""
    init_from: str = ""
    """Start from the weights of this run directory or checkpoint (a warm start) instead of random ones: every
    parameter of the same name and shape is copied; the others (a learned time constant the source lacks,
    say) start as a fresh model's. The optimiser, schedule and data start afresh. Empty: random weights."""
    resume: bool = False
    """Continue the run in --out from its checkpoint (same config; --steps may grow)."""
    threads: int = 0
    """torch CPU threads per process; 0: automatic, half of the cores this process may use (train/threads.py:
    more threads collapse beside another busy process). Results are deterministic for a fixed seed and
    thread count."""
    device: str = "cpu"
    """cpu, or cuda (under torchrun, rank r uses GPU LOCAL_RANK; see train/distributed.py)."""
    native: bool = True
    """On the CPU, MT-AFA-PredNet's forward and backward in C (model/native.c, built once with the system's C
    compiler; about 1.35x the frames/s at the default batch); --no-native, or no compiler, runs model/fused.py's
    torch form. The same function to float rounding."""
    max_loss: float = 10.0
    """A loss above this (or NaN) stops the run: the error units lie in [0, 1], so it has exploded."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        """One-line ValueErrors naming the flag."""
        positive = {"steps": self.steps, "batch": self.batch, "eval_every": self.eval_every}
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        if self.window < 2:
            raise ValueError(f"--window must be >= 2 (the first frame is never scored), got {self.window}")
        if not 0 <= self.open_loop <= self.window - 3:
            raise ValueError(f"--open-loop must be in [0, --window - 3 = {self.window - 3}] (two teacher-forced "
                             f"frames at least), got {self.open_loop}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"--lr must be a positive number, got {self.lr}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"--val-fraction must be in (0, 1), got {self.val_fraction}")
        if self.threads < 0:
            raise ValueError(f"--threads must be >= 0 (0: automatic), got {self.threads}")
        if self.sampling not in ("streams", "windows"):
            raise ValueError(f"--sampling must be streams or windows, got {self.sampling!r}")
        if self.split not in ("episode", "variant"):
            raise ValueError(f"--split must be episode or variant, got {self.split!r}")
        if not isinstance(self.units, int) or self.units < 0:
            raise ValueError(f"--units must be an integer >= 0 (0: the preset's), got {self.units!r}")
        if self.units and self.model not in ("mtafa", "mtafa_noaction"):
            raise ValueError(f"--units sets the generative units of mtafa and mtafa_noaction, not of {self.model}")
        if self.head not in ("", "residual", "direct"):
            raise ValueError(f"--head must be direct or residual, got {self.head!r}")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"--device must be cpu or cuda, got {self.device!r}")
        if self.lr_schedule not in ("cosine", "constant"):
            raise ValueError(f"--lr-schedule must be cosine or constant, got {self.lr_schedule!r}")
        if self.unit_norm_targets not in ("", "on", "off"):
            raise ValueError(f"--unit-norm-targets must be on or off, got {self.unit_norm_targets!r}")
        if self.target_bias not in ("", "with", "without"):
            raise ValueError(f"--target-bias must be with or without, got {self.target_bias!r}")
        if self.upper_targets not in ("", "detached", "trained"):
            raise ValueError(f"--upper-targets must be detached or trained, got {self.upper_targets!r}")
        if self.pixel_loss not in ("", "squared", "absolute", "cross_entropy"):
            raise ValueError(f"--pixel-loss must be squared, absolute or cross_entropy, got {self.pixel_loss!r}")
        if not (math.isfinite(self.onset_weight) and self.onset_weight >= 0):
            raise ValueError(f"--onset-weight must be a number >= 0, got {self.onset_weight}")
        if self.onset_weight and self.sampling != "streams":
            raise ValueError("--onset-weight needs --sampling streams")
        if self.grad_clip < 0 or self.log_every < 0:
            raise ValueError("--grad-clip and --log-every must be >= 0")
        rerun_words(self.rerun)

    def to_dict(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v)
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["data"] = str(values["data"])
        values["out"] = Path(values["out"])
        values["val_variants"] = tuple(values.get("val_variants", ()))
        return cls(**values)

    def differences(self, other: TrainConfig) -> list[str]:
        """Fields (other than the resumable ones) whose values differ, as 'name: a != b'."""
        mine, theirs = self.to_dict(), other.to_dict()
        return [f"{k}: {mine[k]!r} != {theirs.get(k)!r}" for k in mine
                if k not in RESUMABLE_FIELDS and k not in ("data", "out") and mine[k] != theirs.get(k)]
