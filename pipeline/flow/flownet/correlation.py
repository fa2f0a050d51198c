"""FlowNetC's correlation layer in plain PyTorch (no CUDA extension).

Same result as the ports' layers (flownet2's ``Correlation(pad_size=20, kernel_size=1,
max_displacement=20, stride1=1, stride2=2)`` and FlowNetPytorch's
``spatial_correlation_sample(patch_size=21, dilation_patch=2)``): for every offset (dy, dx) on the
grid -20, -18, ..., 20 the channel mean of ``first * second`` shifted by that offset, zero where the
shifted position falls outside. One channel per offset, dy-major: channel ``i * 21 + j`` holds
``dy = (i - 10) * 2, dx = (j - 10) * 2``.
"""

import torch
import torch.nn.functional as F


def correlation_offsets(max_displacement: int = 20, stride: int = 2) -> list[tuple[int, int]]:
    """The (dy, dx) offsets in channel order (dy-major)."""
    steps = range(-max_displacement, max_displacement + 1, stride)
    return [(dy, dx) for dy in steps for dx in steps]


def correlate(
    first: torch.Tensor, second: torch.Tensor, max_displacement: int = 20, stride: int = 2
) -> torch.Tensor:
    """Correlation volume of two feature maps.

    first, second: (B, C, H, W). Returns (B, D, H, W) with D = (2 * max_displacement // stride + 1)^2,
    ``out[:, k, y, x] = sum_c first[:, c, y, x] * second[:, c, y + dy_k, x + dx_k] / C``.

    A shift-and-multiply loop over the offsets: the extra memory is one (B, C, H, W) product at a
    time, where an unfold of the displacement window would hold D copies of ``second``.
    """
    _, channels, height, width = first.shape
    m = max_displacement
    padded = F.pad(second, (m, m, m, m))
    planes = [
        (first * padded[:, :, m + dy : m + dy + height, m + dx : m + dx + width]).sum(dim=1)
        for dy, dx in correlation_offsets(max_displacement, stride)
    ]
    return torch.stack(planes, dim=1) / channels
