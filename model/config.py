"""`ModelConfig`: one frozen config for MT-AFA-PredNet and its baselines, saved as JSON in checkpoints.

Every tuple field has one entry per layer, bottom (the frame, layer 1 of the paper) first; the number of
layers L is their common length. `PRESETS` holds the time-constant settings of the paper.
"""

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

HEADS = ("residual", "direct")
LEAKS = ("output", "cell")
PIXEL_LOSSES = ("squared", "absolute", "cross_entropy")


@dataclass(frozen=True)
class ModelConfig:
    image_shape: tuple[int, int] = (8, 12)
    """(H, W) of a camera frame; each must be divisible by pool_size ** (L - 1)."""
    target_channels: tuple[int, ...] = (1, 4, 8)
    """Channels of the target X_l and prediction X-hat_l (Eq 6, 7); the first is the frame's channels."""
    unit_channels: tuple[int, ...] = (4, 8, 8)
    """Channels of each generative unit's ConvLSTM output R^d_l (Eq 9). Small on purpose: an 8x12 binary
    frame holds little, and the 2-core CPU must train at >= 100 sequences/s and step the online loop in a
    fraction of the 20 ms control period (bench/model.py)."""
    num_units: int = 3
    """N, generative units per layer, mixed by the action attention (Eq 5, 10)."""
    taus: tuple[float, ...] = (1.0, 1.1, 1.3)
    """Time constant tau_l per layer (Eq 9, Table 1); tau = 1 is a plain ConvLSTM update."""
    learn_taus: bool = False
    """Whether the time constants are trained: tau_l = 1 + softplus(theta_l), theta_l a parameter that starts
    at `taus` (so tau_l >= 1 throughout, Eq 9 never extrapolates). Off: the paper's fixed tau_l."""
    leak: str = "output"
    """What Eq 9 leaks: "output", the paper's R^d(t) = (1 - 1/tau) R^d(t-1) + (1/tau) ConvLSTM_d(...), whose
    memory sits in the ConvLSTM cell alike in every layer; or "cell", the multiple-timescale RNN's form
    (Yamashita & Tani 2008), a departure from the paper: the cell leaks too, c(t) = (1 - 1/tau) c(t-1) +
    (1/tau) (f c(t-1) + i g), so that a slow layer's cell changes slowly whatever its gates do."""
    kernel_size: int = 3
    """All convolutions (Table 1)."""
    padding: int = 1
    """Must be kernel_size // 2 so every convolution keeps the layer's spatial size (Table 1)."""
    pool_size: int = 2
    """Max-pooling between layers (Eq 6, Table 1), and the stride of the top-down DeConv (Eq 9)."""
    action_dim: int = 2
    """A, the motor action a(t): the left and right wheel velocity commands in rad/s."""
    action_scale: float = 0.1
    """Fixed factor on the raw action before the attention or LSTM sees it: wheel velocities reach about
    15 rad/s, and O(1) inputs keep the softmax out of saturation at initialisation."""
    use_action: bool = True
    """False: the N units are mixed with equal weights, independent of the action (with num_units = 1,
    the PredNet ablation) and the LSTM baseline ignores the action."""
    head: str = "direct"
    """Bottom-layer output (model/interface.py pixel_head): "direct", the paper's f(Conv(R_1)) (Eq 7), or
    "residual", the last frame plus a learned change (it starts at copy-last-frame). Direct is the default:
    with the squared pixel loss it reached a lower validation MSE than the residual head after 3000 steps
    (0.00702 vs 0.00746 for MT-AFA-PredNet, and lower for every baseline; assets/model/RECIPE.md). The
    residual head only won under PredNet's L1 loss, which it kept away from the blank-frame start."""
    pixel_loss: str = "squared"
    """The frame layer's loss term: "squared", the mean of the squared error units E_1 (the next-frame MSE),
    or "absolute", PredNet's mean of E_1 (an L1 loss). Squared is the default: a pixel changes on about 1.5%
    of the steps, and for a binary pixel the L1-optimal prediction is its median, the last frame's value
    unless a change is more likely than not, so L1 training stays next to copy-last-frame; the squared
    loss is minimised by the probability of a change (see RECIPE.md of the shipped model for the runs).
    "cross_entropy": the mean binary cross-entropy of the frame's pixels (a departure from the paper, which
    states no loss), minimised by the same probability; its gradient at the residual head's logit is
    prediction - frame, where the squared loss's is that times twice p (1 - p), which vanishes as a wrong
    pixel grows confident. It needs the residual head: the direct head's clamp outputs exact 0s and 1s."""
    layer_loss_weights: tuple[float, ...] = (1.0, 0.1, 0.1)
    """lambda_l of the PredNet loss: the weight of layer l's mean error units (0.1 above the frame, as the
    PredNet "L_all" model)."""
    detach_targets: bool = True
    """Whether an upper layer's loss term sees its target X_l (Eq 6) as a constant. The paper gives no
    loss; PredNet's (Lotter et al. 2017) lets the term's gradient reach the target convolution, and its
    cheapest minimum is then a target that never changes: trained that way, the model's layer-3
    representation moved at 0.01% of layer 1's and two layer-2 target channels were constant zero
    (RECIPE.md). Detached (the default), the term only trains the layer's prediction to follow its target,
    and the target convolution learns from what its errors do for the layers above and the pixel loss.
    Predictions are the same either way; only training differs."""
    target_bias: bool = False
    """Whether the target convolutions of Eq 6 have a bias. Without one (the default), a target X_l is zero
    where the errors below are zero: an upper layer sees the absence of surprise as silence, and a target
    channel can only go constant if all of its weights turn negative. With a bias, a channel whose bias
    drifts below what the sparse errors (a pixel changes on ~1.5% of the steps) can overcome is dead for
    good: 12% of layer 3's channels at initialisation, 25-50% after training (RECIPE.md). Checkpoints
    written before this field existed load with True, as they were trained."""
    unit_norm_targets: bool = True
    """Whether each target convolution's filters (one per output channel of Eq 6) are used at unit L2 norm
    (w / |w|, a weight normalisation without a learned gain). With detached targets nothing in the loss holds
    their scale, and it drifted up: layer 3's mean error grew from 0.03 to 0.4 over 8000 steps while the
    next-frame error stalled (RECIPE.md). At unit norm a target is as large as the errors below it.
    Checkpoints written before this field existed load with False, as they were trained."""
    lstm_hidden: int = 128
    """Hidden size of the LSTM baselines."""
    convlstm_channels: int = 35
    """Hidden channels of the single-layer action-conditioned ConvLSTM baseline: 35 gives 48,336
    parameters, next to MT-AFA-PredNet's 48,016 with the default channels."""

    def __post_init__(self) -> None:
        _require(len(self.image_shape) == 2 and all(_is_int(s) and s > 0 for s in self.image_shape),
                 "image_shape", self.image_shape, "must be two positive ints (H, W)")
        num_layers = len(self.unit_channels)
        _require(num_layers >= 1, "unit_channels", self.unit_channels, "needs at least one layer")
        for name in ("target_channels", "taus", "layer_loss_weights"):
            value = getattr(self, name)
            _require(len(value) == num_layers, name, value,
                     f"needs one entry per layer ({num_layers}, the length of unit_channels)")
        for name in ("target_channels", "unit_channels"):
            value = getattr(self, name)
            _require(all(_is_int(c) and c >= 1 for c in value), name, value, "must be positive ints")
        for layer, tau in enumerate(self.taus):
            _require(math.isfinite(tau) and tau >= 1.0, f"taus[{layer}]", tau,
                     "must be >= 1 (Eq 9 mixes 1 - 1/tau of the old state; tau < 1 would extrapolate)")
        _require(isinstance(self.learn_taus, bool), "learn_taus", self.learn_taus, "must be a bool")
        _require(self.leak in LEAKS, "leak", self.leak, f"must be one of {LEAKS}")
        _require(all(math.isfinite(w) and w >= 0 for w in self.layer_loss_weights), "layer_loss_weights",
                 self.layer_loss_weights, "must be finite and >= 0")
        _require(_is_int(self.num_units) and self.num_units >= 1, "num_units", self.num_units, "must be >= 1")
        _require(_is_int(self.kernel_size) and self.kernel_size >= 1 and self.kernel_size % 2 == 1,
                 "kernel_size", self.kernel_size, "must be a positive odd int")
        _require(self.padding == self.kernel_size // 2, "padding", self.padding,
                 f"must be kernel_size // 2 = {self.kernel_size // 2} to keep the spatial size")
        _require(_is_int(self.pool_size) and self.pool_size >= 1, "pool_size", self.pool_size, "must be >= 1")
        factor = self.pool_size ** (num_layers - 1)
        _require(all(s % factor == 0 for s in self.image_shape), "image_shape", self.image_shape,
                 f"must be divisible by pool_size ** (L - 1) = {factor} for L = {num_layers} layers")
        _require(_is_int(self.action_dim) and self.action_dim >= 1, "action_dim", self.action_dim, "must be >= 1")
        _require(math.isfinite(self.action_scale) and self.action_scale > 0, "action_scale", self.action_scale,
                 "must be finite and > 0")
        _require(isinstance(self.use_action, bool), "use_action", self.use_action, "must be a bool")
        _require(self.head in HEADS, "head", self.head, f"must be one of {HEADS}")
        _require(self.pixel_loss in PIXEL_LOSSES, "pixel_loss", self.pixel_loss, f"must be one of {PIXEL_LOSSES}")
        _require(self.pixel_loss != "cross_entropy" or self.head == "residual", "pixel_loss", self.pixel_loss,
                 "needs head='residual' (the direct head's clamp gives log(0))")
        _require(_is_int(self.lstm_hidden) and self.lstm_hidden >= 1, "lstm_hidden", self.lstm_hidden,
                 "must be >= 1")
        _require(isinstance(self.detach_targets, bool), "detach_targets", self.detach_targets, "must be a bool")
        _require(isinstance(self.target_bias, bool), "target_bias", self.target_bias, "must be a bool")
        _require(isinstance(self.unit_norm_targets, bool), "unit_norm_targets", self.unit_norm_targets, "must be a bool")
        _require(_is_int(self.convlstm_channels) and self.convlstm_channels >= 1, "convlstm_channels",
                 self.convlstm_channels, "must be >= 1")

    @property
    def num_layers(self) -> int:
        return len(self.unit_channels)

    def layer_shape(self, layer: int) -> tuple[int, int]:
        """(h, w) of layer `layer` (0 = the frame)."""
        factor = self.pool_size ** layer
        return self.image_shape[0] // factor, self.image_shape[1] // factor

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"ModelConfig.from_dict: unknown fields {unknown} (known: {sorted(known)})")
        values = {key: tuple(value) if isinstance(value, list) else value for key, value in data.items()}
        # Written before the field existed: those models were built, and trained, with biased targets.
        values.setdefault("target_bias", True)
        values.setdefault("unit_norm_targets", False)
        return cls(**values)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _require(ok: bool, field: str, value: Any, why: str) -> None:
    if not ok:
        raise ValueError(f"ModelConfig.{field}={value!r}: {why}")


PRESETS: dict[str, ModelConfig] = {
    # Table 1, the line-tracer experiment: the default.
    "table1": ModelConfig(),
    # The time constants quoted under Figures 5-7.
    "figures": ModelConfig(taus=(1.0, 1.3, 2.0)),
    # Every layer a plain ConvLSTM: the multiple-time-scale ablation.
    "tau1": ModelConfig(taus=(1.0, 1.0, 1.0)),
    # Table 1 with twice the channels in every layer (about 4x the parameters): the capacity lever.
    "wide": ModelConfig(target_channels=(1, 8, 16), unit_channels=(8, 16, 16)),
    # Slow upper layers that can remember: half-lives of 0, 2.4 and 11 steps (0.02 s each) for Eq 9's leak,
    # against under one step for Table 1's (issue 19; the multiple-timescale RNN the paper cites used 5 and 70).
    "slow": ModelConfig(taus=(1.0, 4.0, 16.0)),
    # Time constants trained (learn_taus), every layer starting at tau = 2: which layers slow down is the
    # data's choice.
    "learned": ModelConfig(taus=(2.0, 2.0, 2.0), learn_taus=True),
    # The multiple-timescale RNN's form with slow upper layers: the cell leaks too (a departure from Eq 9).
    "slow_cell": ModelConfig(taus=(1.0, 4.0, 16.0), leak="cell"),
    # Section 4.2 (the line variants): "2-layer network with 3 GU units on each layer". The paper gives no
    # taus for it; these are Table 1's bottom and top layers (1.0 and 1.3), with Table 1's channels.
    "two_layer": ModelConfig(target_channels=(1, 4), unit_channels=(4, 8), taus=(1.0, 1.3),
                             layer_loss_weights=(1.0, 0.1)),
}
