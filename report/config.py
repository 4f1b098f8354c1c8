"""`ReportConfig`: what `linetracer-report` regenerates, and the two budgets (quick for CI, full)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from robot import TRACK_NAMES
from robot.sim import SimConfig
from robot.tracks import VARIANT_REGION

# The tracks of the report: the paper's base closed track, its three variants (section 4.2) and the
# junction track, where only the action tells which way the image will move.
REPORT_VARIANTS = ("base", "variant1", "variant2", "variant3", "junction")
STADIUM_VARIANTS = ("variant1", "variant2", "variant3")
DT_S = SimConfig().control_dt_s
"""The control period of the recorded drives (0.02 s): one dataset step."""
VARIANT_REGION_M = (*VARIANT_REGION.x_range_m, *VARIANT_REGION.y_range_m)
"""x0, x1, y0, y1 of the region where the variants differ (section 4.2)."""
# The baselines every claim-1 table holds, next to MT-AFA-PredNet (model/ names). mtafa_noaction is the
# capacity-matched no-action control (N = 3 units mixed equally); prednet (N = 1) has a third of the
# parameters; convlstm_action is one action-conditioned ConvLSTM layer of the same size (48,336 parameters).
TRAINED_MODELS = ("mtafa", "mtafa_noaction", "prednet", "lstm", "lstm_action", "convlstm_action")
MODEL_HEADS = {"convlstm_action": "residual"}
"""Pixel heads other than the trainer's default (direct). With the direct head convlstm_action predicts the
blank frame from the first steps and never leaves it (every output below 0, where the clamp passes no
gradient: val MSE fixed at 0.209, the blank frame's, after 600 steps at seeds 0, 1 and 2; RECIPE.md saw the
same), so it gets the residual head, which starts at copy-last-frame."""
# The time-constant presets compared in claim 2 (model.PRESETS names); table1 is the paper's. Each is
# trained at every seed.
TAU_PRESETS = ("table1", "figures", "tau1")
# The paper's section 4.2 network (2 layers, N = 3), trained at every seed for the claims of that section
# (3 and the context probe), next to the 3-layer table1 network.
SECTION42_PRESET = "two_layer"


@dataclass(frozen=True)
class Budget:
    """The size of one report: data, training and analysis."""

    episodes: int
    """Episodes per track."""
    steps: int
    """Control steps per episode (0.02 s each)."""
    train_steps: int
    """Optimizer steps of every trained model."""
    validations: int
    """Validations of each training run (on whole held-out episodes): its checkpoints' history."""
    batch: int
    window: int
    analysis_steps: int
    """Steps of each held-out episode that the representation analyses (claims 2, 4, 5) run over."""
    probe_after_steps: int
    """The context probe (claim 7) follows each drive this many steps after it leaves the variant region
    (or after a merge of the junction track)."""
    delay_tracks: tuple[str, ...]
    """Tracks of the delay-compensation drives (section 8)."""
    delays: tuple[int, ...]
    """Sensor delays K of section 8 (0, the reference, is always driven)."""
    delay_laps: int
    """Laps per drive (0: drive delay_max_steps steps)."""
    delay_max_steps: int
    """Most control steps per drive."""
    cue_episodes: int = 80
    """Cue-delay drives to train the claim-7 networks on (and as many with delays up to 25, for 7c)."""
    cue_test_episodes: int = 40
    """Held-out cue-delay drives the claim-7 networks are scored on (the power calculation's drives)."""
    cue_steps: int = 1900
    """Control steps per cue drive: one lap (about 1850 steps), every delay's pairs twice."""
    cue_train_steps: int = 300
    """Optimizer steps of each claim-7 network (warm-started)."""
    cue_batch: int = 8
    cue_window: int = 161
    """Frames per chunk (report.cue.CUE_WINDOW): longer than the longest delay drove."""
    cue_lr: float = 5e-3
    """A warm start's learning rate: a third of a fresh run's."""
    cue_onset_weight: float = 100.0
    """linetracer-train --onset-weight of every claim-7 network: a mark's pixels in the frame where it enters the
    view weigh 101 ordinary ones (a departure from the paper's loss). Without it (0) no network learned to keep
    a cue out of view in 300 steps: every mean gain at D >= 25 between -0.0023 and +0.0007 in the first full
    report with the experiment, against 0.20 at D = 25 for the slow_cell network with it (assets/model/RECIPE.md, cue runs)."""
    cue_networks: tuple[str, ...] = ()
    """The `report.cue.CUE_RUNS` trained (their names without the seed, e.g. "cue-mtafa-slow"); () every one."""


BUDGETS = {
    # Every figure and table of the full report in about 1.5 minutes on 2 cores (README): numbers too small
    # to mean anything.
    "quick": Budget(episodes=2, steps=150, train_steps=30, validations=1, batch=8, window=12, analysis_steps=150,
                    probe_after_steps=40,
                    delay_tracks=("base",), delays=(15,), delay_laps=0, delay_max_steps=100,
                    cue_episodes=2, cue_test_episodes=2, cue_steps=1000, cue_train_steps=2, cue_batch=2,
                    # the networks of 7a-7c and 7e only: the smoke run exercises every rule, not every baseline
                    cue_networks=("cue-mtafa-slow", "cue-mtafa-learned", "cue-mtafa-tau1", "cue-mtafa-slow_cell",
                                  "cue-mtafa-learned-short")),
    # The committed report: the default training budget of linetracer-train. 2000 steps (40 s, 10 m at
    # 0.25 m/s) from the track's start pose: the car enters the variant region after about 830 steps and
    # leaves it after about 1130, so every drive has 800 steps after it (the context probe) and passes
    # the same places of the stadium. 20 episodes per track: 4 held out per track and seed. Delays up to
    # 20: with the project's controller (a camera look-ahead of 12-20 cm) a delay only starts to cost
    # tracking at about K = 15 (0.3 s).
    "full": Budget(episodes=20, steps=2000, train_steps=3000, validations=4, batch=16, window=12, analysis_steps=1000,
                   probe_after_steps=300,
                   delay_tracks=TRACK_NAMES, delays=(2, 5, 10, 15, 20), delay_laps=1, delay_max_steps=4000),
}


@dataclass(frozen=True)
class ReportConfig:
    """Regenerate the report on the paper's line-tracer findings: data, models, figures and verdicts."""

    out: Path = Path("runs/report")
    """Everything lands here: data.zarr, runs/, figures/*.png and report.md."""
    mode: str = "full"
    """full: the committed report (137 min on 2 cores with claim 7's cue-delay experiment, 112 of them training:
    docs/measurements.md); quick: the same pipeline on a tiny budget (about two minutes)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds of every trained model (the spread of claim 1 and 6)."""
    data_seed: int = 0
    """Seed of the collection."""
    workers: int = 2
    """Training processes run side by side (one torch thread each), and as many linetracer-run drives of
    section 8 at a time."""
    progress: bool = True
    """Progress bars."""
    previous: Path | None = Path("docs/report/report.json")
    """The last committed report's report.json: the report lists the verdicts that changed since."""

    @property
    def budget(self) -> Budget:
        return BUDGETS[self.mode]

    def __post_init__(self) -> None:
        if self.mode not in BUDGETS:
            raise ValueError(f"--mode must be one of {', '.join(BUDGETS)}, got {self.mode!r}")
        if len(self.seeds) < 1 or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"--seeds must be distinct and at least one, got {list(self.seeds)}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
