"""The convolutions of model/fused.py (NCHW maps), each with its input and weight gradients.

Two forms of the same linear map, chosen by size (`make_conv`), equal up to float rounding:
- `UnrolledConv`: on a small map the convolution is one matrix over the whole flattened map, (C h w) x (O h' w')
  (the kernel's Toeplitz matrix, zero where the kernel does not reach, so the padding is in it). One matrix
  product per call and no data movement; on a 2x3 map it even does less arithmetic than the kernel (the
  border), and the library convolution's fixed cost per call (0.1-0.3 ms on these maps) is gone.
- `KernelConv`: torch's convolution (oneDNN) in channels-last memory, 1.5-4x faster than NCHW for these
  channel counts, for the maps where the unrolled matrix would be large (the gates of layers 1 and 2).
Weight gradients are computed once over all time steps of a sequence, the steps stacked as the batch: each
form allocates the time buffers its weight gradient reads (`buffer`), in its own memory format.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F

_aten = torch.ops.aten
_CL = torch.channels_last

# An unrolled matrix up to this many entries (0.5 MB of float32) is cheaper than the library call.
MAX_UNROLLED_ENTRIES = 1 << 17
# Up to this batch (the online step) a kernel convolution runs in NCHW.
SMALL_BATCH = 4


@functools.lru_cache(maxsize=None)
def _unrolled_index(in_shape: tuple[int, int], out_shape: tuple[int, int], in_channels: int, out_channels: int,
                    kernel: int, padding: int, stride: int, transposed: bool,
                    device: torch.device = torch.device("cpu")) -> tuple[torch.Tensor, torch.Tensor]:
    """(matrix entries, weight entries): where each kernel weight lands in the (C h w, O h' w') matrix. A
    stride-1 convolution reads input (y + ky - padding, x + kx - padding) for output (y, x), weight (O, C, k, k);
    a transposed one (kernel = stride, no padding, weight (C, O, k, k)) writes output (s y + ky, s x + kx) from
    input (y, x)."""
    (hi, wi), (ho, wo) = in_shape, out_shape
    ky, kx, yo, xo = (g.reshape(-1) for g in torch.meshgrid(
        torch.arange(kernel), torch.arange(kernel), torch.arange(ho), torch.arange(wo), indexing="ij"))
    if transposed:
        valid = (yo % stride == ky) & (xo % stride == kx)
        yi, xi = yo // stride, xo // stride
    else:
        yi, xi = yo + ky - padding, xo + kx - padding
        valid = (yi >= 0) & (yi < hi) & (xi >= 0) & (xi < wi)
    ky, kx, yo, xo, yi, xi = (v[valid] for v in (ky, kx, yo, xo, yi, xi))  # (V,) one per tap and output place
    c = torch.arange(in_channels)[None, :, None]  # (1, C, 1)
    o = torch.arange(out_channels)[None, None, :]  # (1, 1, O)
    row = c * (hi * wi) + (yi * wi + xi)[:, None, None]  # (V, C, 1)
    col = o * (ho * wo) + (yo * wo + xo)[:, None, None]  # (V, 1, O)
    tap = (ky * kernel + kx)[:, None, None]
    if transposed:  # weight (C, O, k, k)
        source = (c * out_channels + o) * kernel * kernel + tap
    else:  # weight (O, C, k, k)
        source = (o * in_channels + c) * kernel * kernel + tap
    entries = row * (out_channels * ho * wo) + col  # (V, C, O)
    return entries.reshape(-1).to(device), source.expand_as(entries).reshape(-1).to(device)


def _buffer(memory_format: torch.memory_format, steps: int, batch: int, channels: int, shape: tuple[int, int],
            like: torch.Tensor) -> torch.Tensor:
    """(steps B, C, h, w), step t in rows [t B, (t + 1) B)."""
    return torch.empty(steps * batch, channels, *shape, dtype=like.dtype, device=like.device,
                       memory_format=memory_format)


class UnrolledConv:
    """A convolution as one matrix product over flattened (B, C h w) maps; see the module docstring."""

    memory_format = torch.contiguous_format

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None, in_shape: tuple[int, int],
                 out_shape: tuple[int, int], padding: int, stride: int = 1, transposed: bool = False,
                 forward_weight: torch.Tensor | None = None, forward_bias: torch.Tensor | None = None,
                 backward: bool = True) -> None:
        if transposed:
            in_channels, out_channels = weight.shape[0], weight.shape[1]
        else:
            out_channels, in_channels = weight.shape[0], weight.shape[1]
        self.weight, self.bias = weight, bias
        self.in_channels, self.out_channels = in_channels, out_channels
        self.in_shape, self.out_shape = tuple(in_shape), tuple(out_shape)
        self.entries, self.sources = _unrolled_index(self.in_shape, self.out_shape, in_channels, out_channels,
                                                     weight.shape[-1], padding, stride, transposed, weight.device)
        self.outputs = out_shape[0] * out_shape[1]
        fw = weight if forward_weight is None else forward_weight
        fb = bias if forward_bias is None else forward_bias
        self.forward_matrix = self._matrix(fw)  # (C h w, O h' w')
        self.forward_bias = None if fb is None else fb.repeat_interleave(self.outputs)  # (O h' w')
        self.backward_matrix = None
        if backward:
            self.backward_matrix = (self.forward_matrix if forward_weight is None else self._matrix(weight)).t()

    def _matrix(self, weight: torch.Tensor) -> torch.Tensor:
        rows = self.in_shape[0] * self.in_shape[1] * self.in_channels
        cols = self.outputs * self.out_channels
        # Out of place and without index lists, so that torch.jit.freeze folds a traced step's matrix into a
        # constant.
        matrix = weight.new_zeros(rows * cols).scatter(0, self.entries, torch.take(weight, self.sources))
        return matrix.view(rows, cols)

    def buffer(self, steps: int, batch: int, like: torch.Tensor, output: bool = False) -> torch.Tensor:
        """A time buffer of this convolution's inputs (or, with `output`, its output gradients)."""
        channels, shape = (self.out_channels, self.out_shape) if output else (self.in_channels, self.in_shape)
        return _buffer(self.memory_format, steps, batch, channels, shape, like)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, h, w) -> (B, O, h', w')."""
        flat = x.reshape(x.shape[0], -1)
        if self.forward_bias is None:
            out = flat @ self.forward_matrix
        else:
            out = torch.addmm(self.forward_bias, flat, self.forward_matrix)
        return out.view(x.shape[0], self.out_channels, *self.out_shape)

    def input_grad(self, grad: torch.Tensor) -> torch.Tensor:
        """(B, O, h', w') output gradient -> (B, C, h, w)."""
        out = grad.reshape(grad.shape[0], -1) @ self.backward_matrix
        return out.view(grad.shape[0], self.in_channels, *self.in_shape)

    def weight_grad(self, inputs: torch.Tensor, grads: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Inputs (N, C, h, w) and output gradients (N, O, h', w') of every call -> (weight, bias) gradients."""
        x = inputs.reshape(inputs.shape[0], -1)
        gy = grads.reshape(grads.shape[0], -1)
        matrix_grad = (x.t() @ gy).view(-1)  # (C h w O h' w')
        weight_grad = self.weight.new_zeros(self.weight.numel())
        weight_grad.index_add_(0, self.sources, matrix_grad[self.entries])
        bias_grad = None if self.bias is None else gy.view(gy.shape[0], self.out_channels, -1).sum((0, 2))
        return weight_grad.view_as(self.weight), bias_grad


class KernelConv:
    """A stride-1 'same' convolution through torch's kernels in channels-last memory; outputs NCHW."""

    memory_format = _CL

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None, shape: tuple[int, int], padding: int,
                 forward_weight: torch.Tensor | None = None, forward_bias: torch.Tensor | None = None,
                 backward: bool = True) -> None:
        self.weight, self.bias, self.padding, self.shape = weight, bias, padding, tuple(shape)
        fw = weight if forward_weight is None else forward_weight
        self.forward_weight = fw.contiguous(memory_format=_CL)
        self.forward_bias = bias if forward_weight is None else forward_bias
        # The input gradient is the convolution with the kernel transposed and flipped.
        self.flipped = weight.transpose(0, 1).flip(2, 3).contiguous(memory_format=_CL) if backward else None

    def buffer(self, steps: int, batch: int, like: torch.Tensor, output: bool = False) -> torch.Tensor:
        channels = self.weight.shape[0] if output else self.weight.shape[1]
        return _buffer(self.memory_format, steps, batch, channels, self.shape, like)

    def raw(self, x: torch.Tensor) -> torch.Tensor:
        """The output in the kernel's channels-last memory (an elementwise op on it is as fast, then convert);
        NCHW at a batch of a few (the online step), where the layout's conversions cost more than they save."""
        if x.shape[0] <= SMALL_BATCH:
            return F.conv2d(x, self.forward_weight.contiguous(), self.forward_bias, padding=self.padding)
        return F.conv2d(x.contiguous(memory_format=_CL), self.forward_weight, self.forward_bias, padding=self.padding)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.raw(x).contiguous()

    def input_grad(self, grad: torch.Tensor) -> torch.Tensor:
        out = F.conv2d(grad.contiguous(memory_format=_CL), self.flipped, padding=self.weight.shape[-1] - 1 - self.padding)
        return out.contiguous()

    def weight_grad(self, inputs: torch.Tensor, grads: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        _, weight_grad, bias_grad = _aten.convolution_backward(
            grads.contiguous(memory_format=_CL), inputs.contiguous(memory_format=_CL),
            self.weight.contiguous(memory_format=_CL), None if self.bias is None else [self.bias.shape[0]], [1, 1],
            [self.padding, self.padding], [1, 1], False, [0, 0], 1, [False, True, self.bias is not None])
        return weight_grad.contiguous(), bias_grad


class KernelDeconv:
    """Eq 9's DeConv (kernel = stride) through torch's transposed convolution; NCHW in and out."""

    memory_format = torch.contiguous_format

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, in_shape: tuple[int, int], stride: int) -> None:
        self.weight, self.bias, self.stride, self.in_shape = weight, bias, stride, tuple(in_shape)

    def buffer(self, steps: int, batch: int, like: torch.Tensor, output: bool = False) -> torch.Tensor:
        if output:
            shape = (self.in_shape[0] * self.stride, self.in_shape[1] * self.stride)
            return _buffer(self.memory_format, steps, batch, self.weight.shape[1], shape, like)
        return _buffer(self.memory_format, steps, batch, self.weight.shape[0], self.in_shape, like)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv_transpose2d(x, self.weight, self.bias, stride=self.stride)

    def input_grad(self, grad: torch.Tensor) -> torch.Tensor:
        # A transposed convolution's input gradient is the strided convolution with its weight.
        return F.conv2d(grad, self.weight, stride=self.stride)

    def weight_grad(self, inputs: torch.Tensor, grads: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, weight_grad, bias_grad = _aten.convolution_backward(
            grads.contiguous(), inputs.contiguous(), self.weight, [self.bias.shape[0]], [self.stride] * 2, [0, 0],
            [1, 1], True, [0, 0], 1, [False, True, True])
        return weight_grad, bias_grad


def make_conv(weight: torch.Tensor, bias: torch.Tensor | None, shape: tuple[int, int], padding: int,
              forward_weight: torch.Tensor | None = None, forward_bias: torch.Tensor | None = None,
              backward: bool = True) -> UnrolledConv | KernelConv:
    """A stride-1 'same' convolution on (B, C, h, w) maps of `shape`, in the cheaper form for its size."""
    entries = (shape[0] * shape[1]) ** 2 * weight.shape[0] * weight.shape[1]
    if entries <= MAX_UNROLLED_ENTRIES:
        return UnrolledConv(weight, bias, shape, shape, padding, forward_weight=forward_weight,
                            forward_bias=forward_bias, backward=backward)
    return KernelConv(weight, bias, shape, padding, forward_weight, forward_bias, backward)


def make_deconv(weight: torch.Tensor, bias: torch.Tensor, in_shape: tuple[int, int], stride: int,
                backward: bool = True) -> UnrolledConv | KernelDeconv:
    """Eq 9's DeConv (kernel = stride, weight (C_in, C_out, s, s)) on (B, C_in, h, w) maps, in the cheaper form."""
    out_shape = (in_shape[0] * stride, in_shape[1] * stride)
    entries = in_shape[0] * in_shape[1] * out_shape[0] * out_shape[1] * weight.shape[0] * weight.shape[1]
    if entries <= MAX_UNROLLED_ENTRIES:
        return UnrolledConv(weight, bias, in_shape, out_shape, 0, stride=stride, transposed=True, backward=backward)
    return KernelDeconv(weight, bias, in_shape, stride)
