"""Hand-written C for MT-AFA-PredNet (model/native.c), where torch's fixed cost per operator on 8x12, 4x6 and
2x3 maps outweighs the arithmetic: the online step (live/native.py's `NativeStep`) and training's sequence
forward and backward (`NativeSequenceFunction`, the same function as model/fused.py's `SequenceFunction`,
with the large gate convolutions still torch's).

The C source is compiled at first use with the system's C compiler (`$CC`, else cc, gcc or clang) into a cache
(`$LINETRACER_CACHE`, else ~/.cache/linetracer) keyed by the source, the compiler and the CPU, and loaded with
ctypes. No compiler, or a compile that fails, makes `load_library` return None with the reason, and the
callers keep their torch forms: the C is an accelerator, never a requirement. `LINETRACER_NATIVE=0`, or
`native_training(False)` around a block, turns training's C path off.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from functools import lru_cache
from pathlib import Path

import torch
import torch.nn.functional as F

from model.fused import Parameters, State, candidate_scale
from model.interface import LAST_FRAME_LOGIT

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("native.c")
ABI = 3
MAX_LAYERS = 8  # LT_MAXL in the C source
_FLAGS = ("-O3", "-fno-trapping-math", "-fPIC", "-shared", "-std=gnu11")


_POINTERS = ctypes.c_void_p * MAX_LAYERS


class Net(ctypes.Structure):
    """model/native.c's `lt_net`, field for field."""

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
        path = cache_dir() / f"native-{key}.so"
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
        _declare(library)
        return library, ""
    return None, f"{Path(compiler).name} could not compile {SOURCE.name} ({why})"


_I32 = ctypes.c_int32


class _Seq(ctypes.Structure):
    """model/native.c's `lt_seq`, field for field."""

    _fields_ = [("net", Net), ("B", _I32), ("T", _I32), ("detach", _I32), ("learn_tau", _I32),
                ("lib", _I32 * MAX_LAYERS)]
    _fields_ += [(name, _POINTERS) for name in ("target_wt", "pred_wt", "gate_wt")]
    _fields_ += [("frames", ctypes.c_void_p), ("attention", ctypes.c_void_p)]
    _fields_ += [(name, _POINTERS) for name in ("G", "SIG", "CT", "CELL", "UNIT", "MIX", "TGT", "UPP", "IDX")]
    _fields_ += [(name, ctypes.c_void_p) for name in ("LOGIT", "predictions", "layer_errors", "squared",
                                                       "grad_predictions", "grad_layer_errors", "grad_squared")]
    _fields_ += [("DZ", _POINTERS), ("dU", _POINTERS * 2), ("dC", _POINTERS * 2), ("dM", _POINTERS * 2),
                 ("dP", ctypes.c_void_p * 2), ("dE", _POINTERS), ("cur", _I32), ("grad_attention", ctypes.c_void_p),
                 ("grad_tau", ctypes.c_double * MAX_LAYERS)]
    _fields_ += [(name, _POINTERS) for name in ("g_target_w", "g_target_b", "g_pred_w", "g_pred_b", "g_gate_w",
                                                "g_gate_b", "g_deconv_w", "g_deconv_b")]
    _fields_ += [("scratch", ctypes.c_void_p)]


def _declare(library: ctypes.CDLL) -> None:
    """Argument and result types of every entry point."""
    net, seq, p, i = ctypes.POINTER(Net), ctypes.POINTER(_Seq), ctypes.c_void_p, ctypes.c_int
    signatures = {"lt_scratch_floats": ([net], ctypes.c_long), "lt_step": ([net, p, p, p, p, p, p], i),
                  "lt_seq_scratch_floats": ([seq], ctypes.c_long), "lt_seq_init": ([seq, p], i),
                  "lt_seq_bottom_up": ([seq, i], i), "lt_seq_layer": ([seq, i, i, p], i),
                  "lt_seq_pixel": ([seq, i], i), "lt_seq_state_out": ([seq, i, p], i),
                  "lt_seq_back_init": ([seq, p], i), "lt_seq_back_pixel": ([seq, i], i),
                  "lt_seq_back_layer": ([seq, i, i], i), "lt_seq_back_gate_input": ([seq, i, i, p], i),
                  "lt_seq_back_swap": ([seq], i), "lt_seq_back_bottom_up": ([seq, i], i)}
    for name, (arguments, result) in signatures.items():
        function = getattr(library, name)
        function.argtypes, function.restype = arguments, result


def conv_weight(weight: torch.Tensor, bias: torch.Tensor | None, scale: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(O, Cin, k, k) and (O,) -> the C layout [ky][kx][cin][opad] and (opad,), the output channels padded to a
    multiple of 8 with zeros, each output channel times `scale` where given."""
    out_channels = weight.shape[0]
    w = weight.detach().float()
    b = bias.detach().float() if bias is not None else w.new_zeros(out_channels)
    if scale is not None:
        w, b = w * scale[:, None, None, None], b * scale
    pad = _round8(out_channels) - out_channels
    return F.pad(w.permute(2, 3, 1, 0), (0, pad)).contiguous(), F.pad(b, (0, pad)).contiguous()


def conv_weight_transposed(weight: torch.Tensor) -> torch.Tensor:
    """(O, Cin, k, k) -> [ky][kx][o][opad(cin)] with the taps flipped: the input gradient as a convolution."""
    w = weight.detach().float().flip(2, 3).permute(2, 3, 0, 1)
    return F.pad(w, (0, _round8(weight.shape[1]) - weight.shape[1])).contiguous()


def deconv_weight(weight: torch.Tensor) -> torch.Tensor:
    """(C_in, C_out, p, p) -> [py][px][cin][cout]."""
    return weight.detach().float().permute(2, 3, 0, 1).contiguous()


def _round8(n: int) -> int:
    return (n + 7) // 8 * 8


_ENABLED = os.environ.get("LINETRACER_NATIVE", "1") != "0"


@contextlib.contextmanager
def native_training(enabled: bool):
    """Training's C path on (where it compiled) or off (model/fused.py's torch form) inside the block."""
    global _ENABLED
    before, _ENABLED = _ENABLED, enabled
    try:
        yield
    finally:
        _ENABLED = before


def sequence_available(g, frames: torch.Tensor) -> bool:
    """Whether `NativeSequenceFunction` runs this sequence: enabled, compiled, float32 on the CPU, at most
    MAX_LAYERS layers."""
    if not _ENABLED or frames.dtype != torch.float32 or frames.device.type != "cpu" or g.num_layers > MAX_LAYERS:
        return False
    if g.head not in ("direct", "residual"):
        return False
    return load_library()[0] is not None


def _pointers(tensors) -> ctypes.Array:
    """A C array of the tensors' data pointers (NULL for None)."""
    return (ctypes.c_void_p * len(tensors))(*[None if t is None else t.data_ptr() for t in tensors])


class _Pool:
    """The internal buffers of runs whose backward is done, by shape and dtype, for the next run of this thread.
    Fresh buffers of a training step (about 15 MB at batch 32 x 12) are fresh pages from the allocator each
    step: 4,900 page faults a step, measured, that a reused buffer does not pay. At most KEEP buffers of a
    shape and LIMIT bytes in all are kept; the rest go back to the allocator as before."""

    KEEP = 4  # buffers of one shape (a run takes at most a few of each)
    LIMIT = 1 << 30  # bytes

    def __init__(self) -> None:
        self.local = threading.local()

    def _free(self) -> dict:
        if not hasattr(self.local, "free"):
            self.local.free, self.local.bytes = {}, 0
        return self.local.free

    def take(self, taken: list, *shape: int, dtype: torch.dtype = torch.float32, zero: bool = False) -> torch.Tensor:
        """A (shape, dtype) buffer, zeroed where asked; appended to `taken`, for `give` once it is unused."""
        stack = self._free().get((shape, dtype))
        if stack:
            tensor = stack.pop()
            self.local.bytes -= tensor.nbytes
            if zero:
                tensor.zero_()
        else:
            tensor = (torch.zeros if zero else torch.empty)(*shape, dtype=dtype)
        taken.append(tensor)
        return tensor

    def give(self, tensors: list) -> None:
        free = self._free()
        for tensor in tensors:
            stack = free.setdefault((tuple(tensor.shape), tensor.dtype), [])
            if len(stack) < self.KEEP and self.local.bytes + tensor.nbytes <= self.LIMIT:
                stack.append(tensor)
                self.local.bytes += tensor.nbytes


_POOL = _Pool()


class _NativeRun:
    """One sequence through model/native.c: the forward at construction (keeping what the backward reads), the
    backward in `backward`. Tensors the C writes or reads stay referenced here for as long as it may."""

    def __init__(self, g, frames: torch.Tensor, attention: torch.Tensor, inv_tau: list[float], p, state,
                 image_shape: tuple[int, int], lib: tuple[bool, ...]) -> None:
        library = load_library()[0]
        L, N = g.num_layers, g.num_units
        B, T = frames.shape[:2]
        self.library, self.g, self.B, self.T, self.lib = library, g, B, T, lib
        q = _Seq()
        net = q.net
        net.L, net.N, net.k, net.pool = L, N, p.gate_weights[0].shape[-1], g.pool
        net.head = {"direct": 0, "residual": 1}[g.head]
        net.leak_cell = int(g.leak_cell)  # (the attention arrives computed: use_action is the online step's)
        shapes = [tuple(image_shape)]
        for _ in range(1, L):
            shapes.append((shapes[-1][0] // g.pool, shapes[-1][1] // g.pool))
        self.shapes = shapes
        for l in range(L):
            net.A[l], net.C[l] = g.target_channels[l], g.unit_channels[l]
            net.h[l], net.w[l] = shapes[l]
            net.exact[l] = int(g.exact_layers[l])
            net.inv_tau[l] = inv_tau[l]
            q.lib[l] = int(lib[l])
        net.last_logit = LAST_FRAME_LOGIT
        q.B, q.T, q.detach = B, T, int(g.detach_targets)
        keep = self.keep = []

        def ptr(tensor: torch.Tensor | None) -> int | None:
            if tensor is None:
                return None
            keep.append(tensor.detach())  # an alias: an output kept by its own graph node would be a cycle
            return tensor.data_ptr()

        self.pooled = []  # internal buffers, back to _POOL when the backward is done

        def zeros(*shape: int) -> torch.Tensor:
            return _POOL.take(self.pooled, *shape, zero=True)

        def empty(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return _POOL.take(self.pooled, *shape, dtype=dtype)

        rows, rows1 = T * B, max(T - 1, 1) * B  # every step's rows; the top-down steps' (at least one row)
        self.gate_forward = [None] * L  # lib layers: (weight channels-last with g doubled, bias, flipped weight)
        self.G, self.DZ = [], []  # per layer the gate inputs and (lib layers) their output gradients
        with torch.no_grad():
            for l in range(L):
                h, w = shapes[l]
                A, C, nc = g.target_channels[l], g.unit_channels[l], N * g.unit_channels[l]
                cin = 2 * A + C * (2 if l + 1 < L else 1)
                weight, bias = p.gate_weights[l], p.gate_biases[l]
                scale = candidate_scale(weight.shape[0], weight)
                if lib[l]:
                    cl = torch.channels_last
                    self.gate_forward[l] = ((weight * scale[:, None, None, None]).contiguous(memory_format=cl),
                                            bias * scale,
                                            weight.transpose(0, 1).flip(2, 3).contiguous(memory_format=cl))
                else:
                    wf, bf = conv_weight(weight, bias, scale)
                    net.gate_w[l], net.gate_b[l] = ptr(wf), ptr(bf)
                    q.gate_wt[l] = ptr(conv_weight_transposed(weight))
                wf, bf = conv_weight(p.prediction_weights[l], p.prediction_biases[l])
                net.pred_w[l], net.pred_b[l] = ptr(wf), ptr(bf)
                q.pred_wt[l] = ptr(conv_weight_transposed(p.prediction_weights[l]))
                if l > 0:
                    wf, bf = conv_weight(p.target_weights[l - 1], p.target_biases[l - 1])
                    net.target_w[l], net.target_b[l] = ptr(wf), ptr(bf)
                    q.target_wt[l] = ptr(conv_weight_transposed(p.target_weights[l - 1]))
                if l + 1 < L:
                    net.deconv_w[l] = ptr(deconv_weight(p.deconv_weights[l]))
                    net.deconv_b[l] = ptr(p.deconv_biases[l].detach().float().contiguous())
                self.G.append(zeros(rows, h, w, cin))
                self.DZ.append(empty(rows1, h, w, 4 * nc) if lib[l] else None)
                q.G[l], q.DZ[l] = ptr(self.G[l]), ptr(self.DZ[l])
                q.SIG[l], q.CT[l] = ptr(empty(rows1, h, w, 4 * nc)), ptr(empty(rows1, h, w, nc))
                q.CELL[l], q.UNIT[l] = ptr(empty(rows, h, w, nc)), ptr(empty(rows, h, w, nc))
                q.MIX[l] = ptr(empty(rows, h, w, C))
                if l > 0:
                    q.TGT[l], q.UPP[l] = ptr(empty(rows, h, w, A)), ptr(empty(rows, h, w, A))
                    q.IDX[l] = ptr(empty(rows, h, w, A, dtype=torch.int32))
                for i in range(2):
                    q.dU[i][l], q.dC[i][l] = ptr(empty(B, h, w, nc)), ptr(empty(B, h, w, nc))
                    q.dM[i][l] = ptr(empty(B, h, w, C))
                q.dE[l] = ptr(empty(B, h, w, 2 * A))
            H, W = shapes[0]
            A0 = g.target_channels[0]
            for i in range(2):
                q.dP[i] = ptr(empty(B, H, W, A0))
            q.LOGIT = ptr(empty(rows1, H, W, A0))
            self.frames = frames.detach().float().contiguous()
            self.attention = attention.detach().float().contiguous()
            q.frames, q.attention = ptr(self.frames), ptr(self.attention)
            self.predictions = torch.empty(B, T, A0, H, W)  # outputs: never pooled
            self.layer_errors, self.squared = torch.empty(B, T, L), torch.empty(B, T)
            q.predictions, q.layer_errors = ptr(self.predictions), ptr(self.layer_errors)
            q.squared = ptr(self.squared)
            q.scratch = None
            q.scratch = ptr(zeros(library.lt_seq_scratch_floats(ctypes.byref(q))))
            self.q, self.ref = q, ctypes.byref(q)
            # The forward, step by step: Eq 6-8, then Eq 9, 10 top-down, then Eq 7's pixel head.
            leaves = [x.detach().float().contiguous() for x in (*state.units, *state.cells, *state.mixed,
                                                                 state.prediction)]
            library.lt_seq_init(self.ref, _pointers(leaves))
            pad = g.padding
            for t in range(T):
                library.lt_seq_bottom_up(self.ref, t)
                if t + 1 == T:
                    break
                for l in reversed(range(L)):
                    z = None
                    if lib[l]:
                        weight, bias, _ = self.gate_forward[l]
                        gate_input = self.G[l][t * B:(t + 1) * B].permute(0, 3, 1, 2)
                        z = F.conv2d(gate_input, weight, bias, padding=pad)
                        z = z.contiguous(memory_format=torch.channels_last)
                    library.lt_seq_layer(self.ref, t, l, None if z is None else z.data_ptr())
                library.lt_seq_pixel(self.ref, t)
            final = [torch.empty(B, *leaf.shape[1:]) for leaf in leaves]  # outputs
            library.lt_seq_state_out(self.ref, 0, _pointers(final))
        self.final = final

    def backward(self, grad_predictions, grad_layer_errors, grad_squared, grad_final, want_attention: bool,
                 want_inv_tau: bool, params):
        """(grad attention, grad inv_tau, the weight gradients flat as `Parameters`, the initial state's)."""
        library, q, g, B, T, L = self.library, self.q, self.g, self.B, self.T, self.g.num_layers
        keep = self.keep

        def ptr(tensor: torch.Tensor | None) -> int | None:
            if tensor is None:
                return None
            tensor = tensor.detach().float().contiguous()
            keep.append(tensor)
            return tensor.data_ptr()

        with torch.no_grad():
            q.grad_predictions, q.grad_layer_errors = ptr(grad_predictions), ptr(grad_layer_errors)
            q.grad_squared = ptr(grad_squared)
            q.learn_tau = int(want_inv_tau)
            grad_attention = torch.zeros_like(self.attention) if want_attention else None
            q.grad_attention = ptr(grad_attention)
            accumulators = {}  # (name, layer) -> the C's weight and bias gradient in its layouts
            convolutions = [("target", l, params.target_weights[l - 1]) for l in range(1, L)]
            convolutions += [("pred", l, params.prediction_weights[l]) for l in range(L)]
            convolutions += [("gate", l, params.gate_weights[l]) for l in range(L) if not self.lib[l]]
            for name, l, weight in convolutions:
                o, cin, k, _ = weight.shape
                gw, gb = torch.zeros(k, k, cin, _round8(o)), torch.zeros(_round8(o))
                accumulators[name, l] = (gw, gb)
                getattr(q, f"g_{name}_w")[l], getattr(q, f"g_{name}_b")[l] = ptr(gw), ptr(gb)
            for l in range(L - 1):
                cin, cout, s, _ = params.deconv_weights[l].shape
                gw, gb = torch.zeros(s, s, cin, cout), torch.zeros(cout)
                accumulators["deconv", l] = (gw, gb)
                q.g_deconv_w[l], q.g_deconv_b[l] = ptr(gw), ptr(gb)
            finals = [None if x is None else x.detach().float().contiguous() for x in grad_final]
            keep.extend(x for x in finals if x is not None)
            library.lt_seq_back_init(self.ref, _pointers(finals))
            pad = g.padding
            for t in reversed(range(T)):
                if t + 1 < T:
                    library.lt_seq_back_pixel(self.ref, t)
                    for l in range(L):
                        library.lt_seq_back_layer(self.ref, t, l)
                        if self.lib[l]:
                            k = params.gate_weights[l].shape[-1]
                            grad_z = self.DZ[l][t * B:(t + 1) * B].permute(0, 3, 1, 2)
                            grad_input = F.conv2d(grad_z, self.gate_forward[l][2], padding=k - 1 - pad)
                            grad_input = grad_input.contiguous(memory_format=torch.channels_last)
                            library.lt_seq_back_gate_input(self.ref, t, l, grad_input.data_ptr())
                    library.lt_seq_back_swap(self.ref)
                library.lt_seq_back_bottom_up(self.ref, t)
            state_grads = [torch.empty_like(x) for x in self.final]
            library.lt_seq_state_out(self.ref, 1, _pointers(state_grads))

            def from_c(name: str, l: int, weight: torch.Tensor, bias: torch.Tensor | None):
                gw, gb = accumulators[name, l]
                o = weight.shape[0]
                return gw[..., :o].permute(3, 2, 0, 1).contiguous(), None if bias is None else gb[:o].clone()

            targets = [from_c("target", l, params.target_weights[l - 1], params.target_biases[l - 1])
                       for l in range(1, L)]
            predictions = [from_c("pred", l, params.prediction_weights[l], params.prediction_biases[l])
                           for l in range(L)]
            gates = []
            for l in range(L):
                weight, bias = params.gate_weights[l], params.gate_biases[l]
                if not self.lib[l]:
                    gates.append(from_c("gate", l, weight, bias))
                elif T == 1:
                    gates.append((torch.zeros_like(weight), torch.zeros_like(bias)))
                else:
                    cl = torch.channels_last
                    k = weight.shape[-1]
                    _, gw, gb = torch.ops.aten.convolution_backward(
                        self.DZ[l].permute(0, 3, 1, 2), self.G[l][:(T - 1) * B].permute(0, 3, 1, 2),
                        weight.contiguous(memory_format=cl), [bias.shape[0]], [1, 1], [pad, pad], [1, 1], False,
                        [0, 0], 1, [False, True, True])
                    gates.append((gw.contiguous(), gb))
            deconvs = []
            for l in range(L - 1):
                gw, gb = accumulators["deconv", l]
                deconvs.append((gw.permute(2, 3, 0, 1).contiguous(), gb.clone()))
            flat = [w for w, _ in targets] + [b for _, b in targets] + [w for w, _ in predictions]
            flat += [b for _, b in predictions] + [w for w, _ in gates] + [b for _, b in gates]
            flat += [w for w, _ in deconvs] + [b for _, b in deconvs]
            grad_inv_tau = torch.tensor([q.grad_tau[l] for l in range(L)]) if want_inv_tau else None
        self.keep = []  # the buffers go with the run; the internal ones to the next
        _POOL.give(self.pooled)
        self.pooled, self.G, self.DZ = [], [], []
        return grad_attention, grad_inv_tau, flat, state_grads


class NativeSequenceFunction(torch.autograd.Function):
    """model/fused.py's `SequenceFunction` (the same inputs and outputs) computed by model/native.c."""

    @staticmethod
    def forward(ctx, g, lib: tuple[bool, ...], image_shape, frames, attention, inv_tau, *rest):
        L = g.num_layers
        count = Parameters.count(L)
        params = Parameters.unflat(L, rest[:count])
        flat = rest[count:]
        state = State(list(flat[:L]), list(flat[L:2 * L]), list(flat[2 * L:3 * L]), flat[3 * L])
        run = _NativeRun(g, frames, attention, [float(v) for v in inv_tau.tolist()], params, state, image_shape, lib)
        outputs = (run.predictions, run.layer_errors, run.squared, *run.final)
        # The run keeps detached aliases only: an output its own graph node holds is a cycle never freed.
        run.predictions, run.layer_errors, run.squared = (x.detach() for x in outputs[:3])
        run.final = [x.detach() for x in run.final]
        ctx.run, ctx.params = run, Parameters.unflat(L, [None if x is None else x.detach() for x in rest[:count]])
        ctx.set_materialize_grads(False)
        return outputs

    @staticmethod
    def backward(ctx, grad_predictions, grad_layer_errors, grad_squared, *grad_final):
        grad_attention, grad_inv_tau, weights, state = ctx.run.backward(
            grad_predictions, grad_layer_errors, grad_squared, grad_final, ctx.needs_input_grad[4],
            ctx.needs_input_grad[5], ctx.params)
        ctx.run = None
        return (None, None, None, None, grad_attention, grad_inv_tau, *weights, *state)
