"""FastConv2d: the same convolution as nn.Conv2d (values and gradients, to float32 rounding), the
same bits on every call and thread count, the input's memory format kept, nn.Conv2d's path where
the transforms do not apply, and the FFT weight gradient against a float64 reference."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pipeline.models import build_model
from pipeline.models.fastconv import FastConv2d, fast_fft_size, fft_grid, fft_weight_grad, nnpack_available

needs_nnpack = pytest.mark.skipif(not nnpack_available(), reason="this torch build or CPU has no NNPACK")


def pair(c_in, c_out, kernel, padding, seed=0):
    torch.manual_seed(seed)
    fast = FastConv2d(c_in, c_out, kernel, 1, padding)
    plain = nn.Conv2d(c_in, c_out, kernel, 1, padding)
    plain.load_state_dict(fast.state_dict())
    return fast, plain


def relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach() - b.detach()).abs().max() / b.detach().abs().max())


def test_fast_fft_sizes():
    assert [fast_fft_size(n) for n in (1, 7, 26, 27, 77, 152, 241)] == [1, 8, 27, 27, 80, 160, 243]
    assert fft_grid((24, 75), (2, 2)) == (27, 80)  # LS-VO's conv2 at the 150x47 input


@needs_nnpack
@pytest.mark.parametrize("layout", [torch.channels_last, torch.contiguous_format])
@pytest.mark.parametrize("case", [
    (64, 64, 5, 2, 24, 75, 32),       # LS-VO's conv2 at 150x47: FFT weight gradient
    (64, 64, 5, 2, 47, 150, 2),       # at 300x94: oneDNN's weight gradient
    (3, 8, (3, 5), (1, 2), 10, 13, 3),  # rectangular kernel and padding
    (8, 4, 3, 0, 9, 7, 1),            # valid convolution, batch of one
])
def test_values_and_gradients_equal_conv2d(case, layout):
    c_in, c_out, kernel, padding, height, width, batch = case
    fast, plain = pair(c_in, c_out, kernel, padding)
    x = torch.randn(batch, c_in, height, width).contiguous(memory_format=layout).requires_grad_()
    x_plain = x.detach().clone().requires_grad_()
    assert fast.runs_transforms(x)
    y, y_plain = fast(x), plain(x_plain)
    grad = torch.randn_like(y_plain)
    y.backward(grad)
    y_plain.backward(grad)
    assert y.shape == y_plain.shape and y.is_contiguous(memory_format=layout)
    assert x.grad.is_contiguous(memory_format=layout)
    assert relative(y, y_plain) < 2e-5
    assert relative(x.grad, x_plain.grad) < 2e-5
    assert relative(fast.weight.grad, plain.weight.grad) < 5e-5
    assert relative(fast.bias.grad, plain.bias.grad) < 5e-5


def test_fft_weight_grad_against_float64():
    torch.manual_seed(1)
    x, grad = torch.randn(4, 6, 11, 17), torch.randn(4, 5, 11, 17)
    weight = torch.zeros(5, 6, 5, 5, dtype=torch.float64, requires_grad=True)
    torch.nn.functional.conv2d(x.double(), weight, padding=2).backward(grad.double())
    assert relative(fft_weight_grad(x, grad, (5, 5), (2, 2)).double(), weight.grad) < 1e-5


@needs_nnpack
def test_same_bits_every_call_and_thread_count():
    fast, _ = pair(64, 64, 5, 2)
    x = torch.randn(8, 64, 24, 75).contiguous(memory_format=torch.channels_last).requires_grad_()
    threads = torch.get_num_threads()
    results = []
    try:
        for count in (2, 1, 2):
            torch.set_num_threads(count)
            x.grad, fast.weight.grad, fast.bias.grad = None, None, None
            y = fast(x)
            y.backward(0.01 + 0.001 * y.detach())
            results.append([y.detach(), x.grad, fast.weight.grad, fast.bias.grad])
    finally:
        torch.set_num_threads(threads)
    for other in results[1:]:
        assert all(torch.equal(a, b) for a, b in zip(results[0], other))


def test_falls_back_to_conv2d_where_transforms_do_not_apply():
    strided = FastConv2d(4, 4, 3, 2, 1)
    x = torch.randn(2, 4, 9, 9)
    assert not strided.runs_transforms(x)
    assert not FastConv2d(4, 4, 3, 1, 1, dilation=2).runs_transforms(x)
    assert not FastConv2d(4, 4, 3, 1, 1).runs_transforms(x.double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not FastConv2d(4, 4, 3, 1, 1).runs_transforms(x)
    plain = nn.Conv2d(4, 4, 3, 2, 1)
    plain.load_state_dict(strided.state_dict())
    assert torch.equal(strided(x), plain(x))


@needs_nnpack
def test_lsvo_conv2_runs_the_transforms_and_keeps_its_state_dict_keys():
    model = build_model("lsvo", (47, 150))
    assert isinstance(model.conv2[0], FastConv2d)
    assert model.conv2[0].runs_transforms(torch.empty(1, 64, 24, 75))
    assert {"conv2.0.weight", "conv2.0.bias"} <= set(model.state_dict())
