"""Is every layer of a PredNet-family model alive? Two numbers per layer over held-out sequences, from the
model's step API (the online computation):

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
    was_training = model.training
    model.eval()
    state = model.init_state(frames.shape[0], frames.device, frames.dtype)
    mixed_seq, target_seq = [], []
    for t in range(frames.shape[1]):
        _, state, internals = model.step(frames[:, t], actions[:, t], state, return_internals=True)
        mixed_seq.append([m.clone() for m in internals.mixed])  # R_l(t + 1)
        target_seq.append([x.clone() for x in internals.targets])  # X_l(t)
    model.train(was_training)
    temporal_std, constant, masks = [], [], []
    for l in range(len(mixed_seq[0])):
        mixed = torch.stack([step[l] for step in mixed_seq], 1)  # (B, T, C_l, h, w)
        temporal_std.append(float(mixed.std(1).mean()))
        if l == 0:
            constant.append(None)
            masks.append(None)
            continue
        targets = torch.stack([step[l] for step in target_seq], 1)  # (B, T, C_l, h, w)
        spread = (targets.amax(1) - targets.amin(1)).amax(dim=(0, 2, 3))  # (C_l,) largest temporal range
        constant.append(float((spread < CONSTANT_RANGE).float().mean()))
        masks.append((spread < CONSTANT_RANGE).tolist())
    first = temporal_std[0] if temporal_std[0] > 0 else float("nan")
    return {"temporal_std": temporal_std, "temporal_std_ratio": [v / first for v in temporal_std],
            "constant_target_channels": constant, "constant_channels": masks}
