"""MT-AFA-PredNet's online step in C (model/native.c's `lt_step`), for the control loop: `NativeStep(model)` is
called like the traced step, `(frame, action, *state leaves) -> (prediction, [attention (L, N)], new state)`, at
batch 1, the new state one flat tensor (`unpack` gives the model's leaves).

model/native.py compiles the C at first use; no compiler, or a compile that fails, makes `NativeStep.create`
return None with the reason, and the caller (live/online.py) keeps the TorchScript trace. The weights are
copied at construction into the layouts the C code reads, so a model trained further afterwards needs a new
`NativeStep`.

Covers the models built on `MTAFAPredNet` (mtafa, mtafa_noaction, prednet): every option of `ModelConfig` they
take, float32 on the CPU.
"""

from __future__ import annotations

import ctypes
import math

import torch

from model.fused import candidate_scale  # the gate layout model/fused.py and the C code share
from model.interface import LAST_FRAME_LOGIT
from model.native import MAX_LAYERS, Net, conv_weight, deconv_weight, load_library


class NativeStep:
    """The C step of one MTAFAPredNet, called like live/online.py's traced `_StepModule`."""

    def __init__(self, model: torch.nn.Module, library: ctypes.CDLL, attention: bool) -> None:
        cfg = model.config
        L, N = cfg.num_layers, cfg.num_units
        self._library, self.attention = library, attention
        net = Net()
        net.L, net.N, net.k, net.pool = L, N, cfg.kernel_size, cfg.pool_size
        net.head = {"direct": 0, "residual": 1}[cfg.head]
        geometry = model._geometry
        net.leak_cell, net.use_action, net.action_dim = int(geometry.leak_cell), int(cfg.use_action), cfg.action_dim
        for l in range(L):
            net.A[l], net.C[l] = cfg.target_channels[l], cfg.unit_channels[l]
            net.h[l], net.w[l] = cfg.layer_shape(l)
            net.exact[l] = int(geometry.exact_layers[l])
        net.action_scale = cfg.action_scale
        net.last_logit = LAST_FRAME_LOGIT
        self._keep = []  # the tensors the structure points into

        def pointer(tensor: torch.Tensor) -> int:
            tensor = tensor.detach().float().contiguous()
            self._keep.append(tensor)
            return tensor.data_ptr()

        with torch.no_grad():
            net.inv_tau[:L] = model._step_inverse_taus()
            p = model._fused_parameters()
            for l in range(L):
                if l > 0:
                    w, b = conv_weight(p.target_weights[l - 1], p.target_biases[l - 1])
                    net.target_w[l], net.target_b[l] = pointer(w), pointer(b)
                w, b = conv_weight(p.prediction_weights[l], p.prediction_biases[l])
                net.pred_w[l], net.pred_b[l] = pointer(w), pointer(b)
                weight = p.gate_weights[l]
                w, b = conv_weight(weight, p.gate_biases[l], candidate_scale(weight.shape[0], weight.float()))
                net.gate_w[l], net.gate_b[l] = pointer(w), pointer(b)
                if l + 1 < L:  # (C_{l+1}, C_l, p, p) -> [py][px][cin][cout]
                    net.deconv_w[l] = pointer(deconv_weight(p.deconv_weights[l]))
                    net.deconv_b[l] = pointer(p.deconv_biases[l])
            if cfg.use_action:
                net.att_w = pointer(model.attention.weight)
                net.att_b = pointer(model.attention.bias)
        net.scratch = None
        scratch = torch.zeros(library.lt_scratch_floats(ctypes.byref(net)))  # borders stay zero
        net.scratch = pointer(scratch)
        self._net = net
        self._net_ref = ctypes.byref(net)
        # The state's leaves in flatten_state's order, and where each starts in the flat state.
        shapes = []
        for part in ("units", "cells", "mixed"):
            for l in range(L):
                channels = cfg.unit_channels[l] * (N if part != "mixed" else 1)
                shapes.append((1, channels, *cfg.layer_shape(l)))
        shapes.append((1, cfg.target_channels[0], *cfg.image_shape))
        self._shapes = shapes
        self._sizes = [math.prod(shape) for shape in shapes]
        self.state_size = sum(self._sizes)
        self._offsets = [4 * sum(self._sizes[:i]) for i in range(len(shapes))]  # bytes
        self._inputs = (ctypes.c_void_p * len(shapes))()
        self._attention_shape = (L, N)
        self._prediction_shape = shapes[-1]
        self._action_size = cfg.action_dim

    @staticmethod
    def create(model: torch.nn.Module, attention: bool = False) -> tuple[NativeStep | None, str]:
        """(the native step of `model`, "") or (None, why there is none)."""
        if not hasattr(model, "_fused_parameters"):
            return None, f"no native step for {getattr(model, 'name', type(model).__name__)}"
        cfg = model.config
        parameter = next(model.parameters())
        if parameter.dtype != torch.float32 or parameter.device.type != "cpu":
            return None, "the native step is float32 on the CPU"
        if cfg.num_layers > MAX_LAYERS or cfg.head not in ("direct", "residual"):
            return None, f"no native step for this configuration (L = {cfg.num_layers}, head {cfg.head})"
        library, why = load_library()
        if library is None:
            return None, why
        return NativeStep(model, library, attention), ""

    def unpack(self, leaves: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> list[torch.Tensor]:
        """The model's state leaves (flatten_state's) from what this step returned: views of the flat state."""
        if len(leaves) != 1:
            return list(leaves)
        return [part.view(shape) for part, shape in zip(leaves[0].split(self._sizes), self._shapes)]

    def __call__(self, frame: torch.Tensor, action: torch.Tensor, *leaves: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(prediction (1, C, H, W), [attention (L, N)], the new state as one flat tensor) from frame i_k
        (1, C, H, W), action a_k (1, A) and the state: the model's leaves, or the flat tensor a call returned."""
        inputs = self._inputs
        if len(leaves) == 1:  # the flat state this step returned
            flat = leaves[0]
            if flat.numel() != self.state_size or flat.dtype != torch.float32 or not flat.is_contiguous():
                raise ValueError(f"NativeStep: a flat state of {self.state_size} float32 values expected")
            base = flat.data_ptr()
            for i, offset in enumerate(self._offsets):
                inputs[i] = base + offset
        else:
            if len(leaves) != len(self._shapes):
                raise ValueError(f"NativeStep: {len(self._shapes)} state tensors expected, got {len(leaves)}")
            kept = []
            for i, (leaf, shape) in enumerate(zip(leaves, self._shapes)):
                if tuple(leaf.shape) != shape:
                    raise ValueError(f"NativeStep: state tensor {i} has shape {tuple(leaf.shape)}, expected {shape}")
                leaf = leaf.detach().to(torch.float32).contiguous()
                kept.append(leaf)
                inputs[i] = leaf.data_ptr()
        frame = frame.to(torch.float32).contiguous()
        action = action.to(torch.float32).contiguous()
        if frame.numel() != self._sizes[-1] or action.numel() != self._action_size:
            raise ValueError(f"NativeStep: a frame {self._prediction_shape} and an action (1, {self._action_size}) "
                             f"expected, got {tuple(frame.shape)} and {tuple(action.shape)}")
        new = torch.empty(self.state_size)
        prediction = torch.empty(self._prediction_shape)
        attention = torch.empty(self._attention_shape) if self.attention else None
        self._library.lt_step(self._net_ref, frame.data_ptr(), action.data_ptr(), inputs, new.data_ptr(),
                              prediction.data_ptr(), None if attention is None else attention.data_ptr())
        if attention is not None:
            return prediction, attention, new
        return prediction, new
