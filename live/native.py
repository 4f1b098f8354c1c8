"""MT-AFA-PredNet's online step in C (live/native_step.c), for the control loop: `NativeStep(model)` is called
like the traced step, `(frame, action, *state leaves) -> (prediction, [attention (L, N)], *new leaves)`, at batch 1.

The C source is compiled at first use with the system's C compiler (`$CC`, else cc, gcc or clang) into a
cache (`$LINETRACER_CACHE`, else ~/.cache/linetracer) keyed by the source, the compiler and the machine, and
loaded with ctypes; no compiler, or a compile that fails, makes `NativeStep.create` return None with the
reason, and the caller (live/online.py) keeps the TorchScript trace. The weights are copied at construction
into the layouts the C code reads, so a model trained further afterwards needs a new `NativeStep`.

Covers the models built on `MTAFAPredNet` (mtafa, mtafa_noaction, prednet): every option of `ModelConfig` they
take, float32 on the CPU.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("native_step.c")
ABI = 2
MAX_LAYERS = 8  # LT_MAXL in the C source
MAX_UNITS = 64  # LT_MAXN
_FLAGS = ("-O3", "-fno-trapping-math", "-fPIC", "-shared", "-std=gnu11")


_POINTERS = ctypes.c_void_p * MAX_LAYERS


class _Net(ctypes.Structure):
    """native_step.c's `lt_net`, field for field."""

    _fields_ = [(name, ctypes.c_int32) for name in ("L", "N", "k", "pool", "head", "leak_cell", "use_action",
                                                    "action_dim")]
    _fields_ += [(name, ctypes.c_int32 * MAX_LAYERS) for name in ("A", "C", "h", "w", "exact")]
    _fields_ += [("inv_tau", ctypes.c_float * MAX_LAYERS), ("action_scale", ctypes.c_float),
                 ("last_logit", ctypes.c_float)]
    _fields_ += [(name, _POINTERS) for name in ("target_w", "target_b", "pred_w", "pred_b", "gate_w", "gate_b",
                                                "deconv_w", "deconv_b")]
    _fields_ += [("att_w", ctypes.c_void_p), ("att_b", ctypes.c_void_p), ("scratch", ctypes.c_void_p)]


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _machine() -> str:
    """The architecture and, on Linux, the CPU's instruction-set flags (what -march=native compiles for)."""
    flags = ""
    try:
        with open("/proc/cpuinfo") as info:
            flags = next((line.split(":", 1)[1].strip() for line in info if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()} {flags}"


def cache_dir() -> Path:
    return Path(os.environ.get("LINETRACER_CACHE") or Path.home() / ".cache" / "linetracer") / "native"


@lru_cache(maxsize=1)
def load_library() -> tuple[ctypes.CDLL | None, str]:
    """(the compiled step, "") or (None, why not). Compiled once per source, compiler and machine."""
    compiler = _compiler()
    if compiler is None:
        return None, "no C compiler (set CC)"
    source = SOURCE.read_bytes()
    machine = _machine()
    why = "failed"
    # -march=native where the compiler takes it (gcc and clang on x86-64); the cache key names the CPU's
    # instruction sets, so a cache shared between machines never hands one another's build.
    for flags in ((*_FLAGS, "-march=native"), _FLAGS):
        key = hashlib.sha256(source + repr((compiler, flags, machine)).encode()).hexdigest()[:16]
        path = cache_dir() / f"native_step-{key}.so"
        if not path.exists():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
                    built = Path(tmp) / path.name
                    result = subprocess.run([compiler, *flags, "-o", str(built), str(SOURCE), "-lm"],
                                            capture_output=True, text=True, timeout=120)
                    if result.returncode != 0:
                        why = (result.stderr.strip().splitlines() or ["failed"])[-1][:200]
                        log.debug("native step: %s %s: %s", compiler, " ".join(flags), why)
                        continue
                    os.replace(built, path)  # atomic: another process never loads half a file
            except (OSError, subprocess.SubprocessError) as err:
                return None, f"compiling the native step failed ({err})"
        try:
            library = ctypes.CDLL(str(path))
            abi = library.lt_abi()
        except (OSError, AttributeError) as err:
            return None, f"loading {path} failed ({err})"
        if abi != ABI:
            return None, f"{path} is ABI {abi}, expected {ABI}"
        library.lt_scratch_floats.argtypes = [ctypes.POINTER(_Net)]
        library.lt_scratch_floats.restype = ctypes.c_long
        library.lt_step.argtypes = [ctypes.POINTER(_Net), *[ctypes.c_void_p] * 6]
        library.lt_step.restype = ctypes.c_int
        return library, ""
    return None, f"{Path(compiler).name} could not compile {SOURCE.name} ({why})"


def _conv_weight(weight: torch.Tensor, bias: torch.Tensor | None, scale: torch.Tensor | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(O, Cin, k, k) and (O,) -> [ky][kx][cin][opad] and (opad,), the output channels padded to a multiple of 8
    with zeros, each output channel times `scale` where given."""
    out_channels = weight.shape[0]
    padded = (out_channels + 7) // 8 * 8
    w = weight.detach().float()
    b = bias.detach().float() if bias is not None else w.new_zeros(out_channels)
    if scale is not None:
        w, b = w * scale[:, None, None, None], b * scale
    laid = torch.zeros(*w.shape[2:], w.shape[1], padded)
    laid[..., :out_channels] = w.permute(2, 3, 1, 0)
    bias_padded = torch.zeros(padded)
    bias_padded[:out_channels] = b
    return laid.contiguous().numpy(), bias_padded.numpy()


class NativeStep:
    """The C step of one MTAFAPredNet, called like live/online.py's traced `_StepModule`."""

    def __init__(self, model: torch.nn.Module, library: ctypes.CDLL, attention: bool) -> None:
        from model.fused import _candidate_scale  # the gate layout model/fused.py and the C code share

        cfg = model.config
        L, N = cfg.num_layers, cfg.num_units
        self._library, self.attention = library, attention
        net = _Net()
        net.L, net.N, net.k, net.pool = L, N, cfg.kernel_size, cfg.pool_size
        net.head = {"direct": 0, "residual": 1}[cfg.head]
        geometry = model._geometry
        net.leak_cell, net.use_action, net.action_dim = int(geometry.leak_cell), int(cfg.use_action), cfg.action_dim
        for l in range(L):
            net.A[l], net.C[l] = cfg.target_channels[l], cfg.unit_channels[l]
            net.h[l], net.w[l] = cfg.layer_shape(l)
            net.exact[l] = int(geometry.exact_layers[l])
        net.action_scale = cfg.action_scale
        from model.interface import LAST_FRAME_LOGIT

        net.last_logit = LAST_FRAME_LOGIT
        self._keep = []  # the arrays the structure points into

        def pointer(array: np.ndarray) -> int:
            array = np.ascontiguousarray(array, dtype=np.float32)
            self._keep.append(array)
            return array.ctypes.data

        with torch.no_grad():
            net.inv_tau[:L] = model._step_inverse_taus()
            p = model._fused_parameters()
            for l in range(L):
                if l > 0:
                    w, b = _conv_weight(p.target_weights[l - 1], p.target_biases[l - 1])
                    net.target_w[l], net.target_b[l] = pointer(w), pointer(b)
                w, b = _conv_weight(p.prediction_weights[l], p.prediction_biases[l])
                net.pred_w[l], net.pred_b[l] = pointer(w), pointer(b)
                weight = p.gate_weights[l]
                w, b = _conv_weight(weight, p.gate_biases[l], _candidate_scale(weight.shape[0], weight.float()))
                net.gate_w[l], net.gate_b[l] = pointer(w), pointer(b)
                if l + 1 < L:  # (C_{l+1}, C_l, p, p) -> [py][px][cin][cout]
                    net.deconv_w[l] = pointer(p.deconv_weights[l].detach().float().permute(2, 3, 0, 1).numpy())
                    net.deconv_b[l] = pointer(p.deconv_biases[l].detach().float().numpy())
            if cfg.use_action:
                net.att_w = pointer(model.attention.weight.detach().float().numpy())
                net.att_b = pointer(model.attention.bias.detach().float().numpy())
        net.scratch = None
        scratch = np.zeros(library.lt_scratch_floats(ctypes.byref(net)), np.float32)  # borders stay zero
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
        self._sizes = [int(np.prod(shape)) for shape in shapes]
        self.state_size = sum(self._sizes)
        self._offsets = [4 * int(at) for at in np.cumsum([0, *self._sizes[:-1]])]  # bytes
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
        if cfg.num_layers > MAX_LAYERS or cfg.num_units > MAX_UNITS or cfg.head not in ("direct", "residual"):
            return None, f"no native step for this configuration (L = {cfg.num_layers}, N = {cfg.num_units})"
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
