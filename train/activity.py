"""Is every layer of a PredNet-family model alive? Two numbers per layer over held-out sequences, from the
model's trace (`MTAFAPredNet.trace`, what the step API computes step after step):

- `temporal_std`: the standard deviation over time of the mixed representation R_l (Eq 10), per episode,
  channel and position, averaged; and its ratio to layer 1's. A layer whose R_l does not move carries no
  information about the sequence, whatever its loss term says.
- `constant_target_channels`: the fraction of the target channels X_l (Eq 6; l >= 2) whose value never
  changes over time at any position of any episode (range below 1e-6); a ReLU target channel that is
  constant is dead: it passes nothing up.
"""

from __future__ import annotations

import torch

# A channel whose temporal range stays below this everywhere counts as constant.
CONSTANT_RANGE = 1e-6


@torch.no_grad()
def layer_activity(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor) -> dict:
    """frames (B, T, 1, H, W), actions (B, T, A), each sequence from the zero state -> per-layer lists
    (bottom first) `temporal_std`, `temporal_std_ratio` (to layer 1) and `constant_target_channels`
    and `constant_channels` (per-channel booleans); layer 1's entries, the frame's, are None."""
    mixed_seq, target_seq = model.trace(frames, actions)  # R_l(t + 1), X_l(t) per layer, (B, T, C_l, h, w)
    temporal_std, constant, masks = [], [], []
    for l, (mixed, targets) in enumerate(zip(mixed_seq, target_seq)):
        temporal_std.append(float(mixed.std(1).mean()))
        if l == 0:
            constant.append(None)
            masks.append(None)
            continue
        spread = (targets.amax(1) - targets.amin(1)).amax(dim=(0, 2, 3))  # (C_l,) largest temporal range
        constant.append(float((spread < CONSTANT_RANGE).float().mean()))
        masks.append((spread < CONSTANT_RANGE).tolist())
    first = temporal_std[0] if temporal_std[0] > 0 else float("nan")
    return {"temporal_std": temporal_std, "temporal_std_ratio": [v / first for v in temporal_std],
            "constant_target_channels": constant, "constant_channels": masks}
