"""Stride-1 convolutions by fast transforms on CPU: LS-VO's conv2 at about twice oneDNN's speed.

LS-VO's conv2 (5x5, 64 -> 64 filters, stride 1) is most of a training step on a CPU, where oneDNN
computes it directly, 2 B C C' k^2 H W multiply-adds a pass. Transforms need far fewer: NNPACK (bundled
with PyTorch's x86-64 and ARM wheels; PyTorch exposes its forward only) computes the forward pass
with tiled FFT / Winograd transforms, and so the input gradient (a stride-1 convolution of the
output gradient with the flipped, transposed kernel); the weight gradient is a correlation of the
input with the output gradient, which `fft_weight_grad` computes over one FFT of each, a product per
frequency contracted over the batch, and an inverse transform evaluated at the k x k taps only.

Measured on a 2-core AVX2 CPU (AMD EPYC), batch 32, float32, conv2 at LS-VO's quick input (2x47x150,
conv2 on 24x75), alone: forward 30-47 ms and input gradient 30-55 ms against oneDNN's 72-100 each,
weight gradient 61-82 ms against 90-130 (the ranges: the host's speed over an evening); in the network
(`benchmarks/bench_roofline.py --layers`) conv2 went from 73 + 173 to 42 + 97 ms. At the paper's 2x94x300
(conv2 on 47x150) the FFT weight gradient lost (449 ms against 366: its spectra, 66 MB, leave the
caches), so it runs only up to `FFT_WEIGHT_GRAD_POINTS` grid points and oneDNN takes the rest.

Results equal oneDNN's convolution to float32 rounding (relative differences about 1e-6 in the
output and input gradient, 1e-5 in the weight gradient), not bit for bit; they are the same bits on
every call and at every thread count (`tests/test_fastconv.py`). The layer falls back to `nn.Conv2d`
wherever the transforms do not apply: other devices, other dtypes (autocast included: bf16 oneDNN
kernels beat float32 transforms where the CPU has bf16 units), strides, dilations and groups, or a
CPU without NNPACK.
"""

from __future__ import annotations

import math
from functools import cache

import torch
from torch import nn

FFT_WEIGHT_GRAD_POINTS = 4096  # largest FFT grid (hf x wf) whose weight gradient beat oneDNN's (see above)


@cache
def nnpack_available() -> bool:
    """Whether this torch build and CPU run NNPACK (the call also initialises it, which its
    convolution needs before the first call)."""
    return bool(torch._nnpack_available())


def fast_fft_size(n: int) -> int:
    """The smallest 5-smooth integer (2^a 3^b 5^c) >= n: the sizes FFTs are fast at."""
    size = n
    while True:
        rest = size
        for prime in (2, 3, 5):
            while rest % prime == 0:
                rest //= prime
        if rest == 1:
            return size
        size += 1


@cache
def _tap_factors(hf: int, wf: int, kernel: tuple[int, int], padding: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Row factor (hf, ky) and column factor (wf // 2 + 1, kx), complex64, of the inverse transform at the
    kernel taps d = a - p (a < k): the circular correlation of a one-sided (rfft2) spectrum P is
    Re(sum_f1 rows[f1, a] sum_f2 cols[f2, b] P[f1, f2]), rows = exp(2 pi i f1 d1 / hf), cols = c_f2 / (hf wf)
    exp(2 pi i f2 d2 / wf), c_f2 = 2 for the half-spectrum's columns that stand for two (1 for column 0
    and, wf even, the last). Separable, so two small products replace one over every frequency."""
    w2 = wf // 2 + 1
    taps = [torch.arange(k, dtype=torch.float64) - p for k, p in zip(kernel, padding)]
    weight = torch.full((w2, 1), 2.0 / (hf * wf), dtype=torch.float64)
    weight[0] = 1.0 / (hf * wf)
    if wf % 2 == 0:
        weight[-1] = 1.0 / (hf * wf)
    rows = torch.polar(torch.ones(hf, kernel[0], dtype=torch.float64),
                       2 * math.pi * torch.arange(hf, dtype=torch.float64).view(-1, 1) * taps[0] / hf)
    cols = torch.polar(weight.expand(w2, kernel[1]),
                       2 * math.pi * torch.arange(w2, dtype=torch.float64).view(-1, 1) * taps[1] / wf)
    return rows.to(torch.complex64), cols.to(torch.complex64)


def fft_grid(x_hw: tuple[int, int], padding: tuple[int, int]) -> tuple[int, int]:
    """FFT grid for the weight gradient of a stride-1 convolution of an (H, W) input: a circular
    correlation equals the linear one at every tap once the grid holds H + p rows (W + p columns),
    since input and output gradient are zero beyond their own sizes."""
    return fast_fft_size(x_hw[0] + padding[0]), fast_fft_size(x_hw[1] + padding[1])


def fft_weight_grad(x: torch.Tensor, grad: torch.Tensor, kernel: tuple[int, int],
                    padding: tuple[int, int]) -> torch.Tensor:
    """Weight gradient of y = conv2d(x, w, stride 1, padding): x (B, C, H, W), grad dL/dy (B, C', H', W')
    -> (C', C, ky, kx), gW[o, c, a] = sum_{b, i} grad[b, o, i] x[b, c, i + a - p], through FFTs."""
    hf, wf = fft_grid(x.shape[-2:], padding)
    spectrum_x = torch.fft.rfft2(x, s=(hf, wf)).flatten(2).permute(2, 0, 1).contiguous()     # (F, B, C)
    spectrum_g = torch.fft.rfft2(grad, s=(hf, wf)).flatten(2).permute(2, 1, 0).contiguous()  # (F, C', B)
    cross = torch.bmm(spectrum_g.conj(), spectrum_x)                                         # (F, C', C)
    rows, cols = _tap_factors(hf, wf, tuple(kernel), tuple(padding))
    half = cross.view(hf, -1, grad.shape[1] * x.shape[1]).transpose(1, 2) @ cols             # (hf, C' C, kx)
    taps = torch.einsum("hqb,ha->qab", half, rows)                                           # (C' C, ky, kx)
    return taps.real.reshape(grad.shape[1], x.shape[1], *kernel)


class _TransformConvolution(torch.autograd.Function):
    """y = conv2d(x, w, b, stride 1, padding p) through NNPACK and FFTs; NCHW inside, x's layout out."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, padding: tuple[int, int]):
        channels_last = x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous()
        layout = torch.channels_last if channels_last else torch.contiguous_format
        x, weight = x.contiguous(), weight.contiguous()
        ctx.save_for_backward(x, weight)
        ctx.padding, ctx.layout = padding, layout
        return torch._nnpack_spatial_convolution(x, weight, bias, list(padding)).contiguous(memory_format=layout)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        x, weight = ctx.saved_tensors
        padding, kernel = ctx.padding, tuple(weight.shape[2:])
        grad = grad.contiguous()
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            flipped = weight.flip(2, 3).transpose(0, 1).contiguous()
            grad_x = torch._nnpack_spatial_convolution(
                grad, flipped, grad.new_zeros(weight.shape[1]), [k - 1 - p for k, p in zip(kernel, padding)])
            grad_x = grad_x.contiguous(memory_format=ctx.layout)
        if ctx.needs_input_grad[1]:
            hf, wf = fft_grid(x.shape[-2:], padding)
            if hf * wf <= FFT_WEIGHT_GRAD_POINTS:
                grad_w = fft_weight_grad(x, grad, kernel, padding)
            else:
                grad_w = torch.ops.aten.convolution_backward(
                    grad, x, weight, None, [1, 1], list(padding), [1, 1], False, [0, 0], 1,
                    [False, True, False])[1]
        if ctx.needs_input_grad[2]:
            grad_b = grad.sum((0, 2, 3))
        return grad_x, grad_w, grad_b, None


class FastConv2d(nn.Conv2d):
    """nn.Conv2d (same parameters, same state dict) computed by fast transforms where they apply
    (see the module docstring); (B, C, H, W) -> (B, C', H', W') in the input's memory format."""

    def runs_transforms(self, x: torch.Tensor) -> bool:
        """Whether this input takes the transform path (else nn.Conv2d's)."""
        return (x.device.type == "cpu" and x.dtype == torch.float32 and self.weight.dtype == torch.float32
                and x.dim() == 4 and not torch.is_autocast_enabled("cpu") and self.stride == (1, 1)
                and self.dilation == (1, 1) and self.groups == 1 and self.padding_mode == "zeros"
                and isinstance(self.padding, tuple) and all(p < k for p, k in zip(self.padding, self.kernel_size))
                and nnpack_available())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.runs_transforms(x):
            return super().forward(x)
        bias = self.bias if self.bias is not None else x.new_zeros(self.out_channels)
        return _TransformConvolution.apply(x, self.weight, bias, self.padding)
