"""The Middlebury colour wheel: the RGB encoding of flow that figures show and networks may train on.

The colour coding is Baker et al.'s (Middlebury ``colorcode.cpp``): hue from the direction on a
55-colour wheel (RY 15, YG 6, GC 4, CB 11, BM 13, MR 6), saturation from the magnitude relative to a
maximum norm; beyond it the colour is darkened by 0.75. Pure +u (right) is red, -u cyan-blue.
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.errors import InputError

_WHEEL_SEGMENTS = (15, 6, 4, 11, 13, 6)  # RY, YG, GC, CB, BM, MR
# per segment and RGB channel: "+" 255, "0" zero, "r" ramp up from 0, "-" ramp down from 255


def color_wheel() -> np.ndarray:
    """(55, 3) float32 RGB 0..255: the Middlebury wheel, red at index 0, then yellow, green, cyan,
    blue, magenta."""
    segments = []
    for n, pattern in zip(_WHEEL_SEGMENTS, ("+r0", "-+0", "0+r", "0-+", "r0+", "+0-")):
        ramp = np.floor(255 * np.arange(n) / n)
        channel = {"+": np.full(n, 255.0), "0": np.zeros(n), "r": ramp, "-": 255 - ramp}
        segments.append(np.stack([channel[c] for c in pattern], axis=1))
    return np.concatenate(segments).astype(np.float32)


def flow_to_color_batch(flow: np.ndarray | torch.Tensor, max_norm: float) -> np.ndarray | torch.Tensor:
    """Colour-code (B, 2, H, W) flow as (B, 3, H, W) float32 RGB in 0..1, a 3-channel network input.

    ``max_norm`` (pixels) is the magnitude of full saturation; larger flow is darkened by 0.75.
    Non-finite flow is black. Returns a tensor for a tensor input (same device), else an array.
    """
    if max_norm <= 0:
        raise InputError(f"flow_to_color: max_norm must be positive, got {max_norm}")
    as_tensor = isinstance(flow, torch.Tensor)
    f = torch.as_tensor(flow, dtype=torch.float32)
    if f.dim() != 4 or f.shape[1] != 2:
        raise InputError(f"flow_to_color_batch: expected flow (B,2,H,W), got {tuple(f.shape)}")
    known = torch.isfinite(f).all(dim=1, keepdim=True)
    u, v = (torch.where(known, f, 0.0) / max_norm).unbind(1)
    wheel = torch.from_numpy(color_wheel()).to(f.device) / 255.0
    n = wheel.shape[0]
    position = (torch.atan2(-v, -u) / torch.pi + 1) / 2 * (n - 1)
    k0 = position.floor().long()
    frac = (position - k0).unsqueeze(1)
    col = ((1 - frac) * wheel[k0].permute(0, 3, 1, 2) + frac * wheel[(k0 + 1) % n].permute(0, 3, 1, 2))
    rad = torch.sqrt(u * u + v * v).unsqueeze(1)
    col = torch.where(rad <= 1, 1 - rad * (1 - col), col * 0.75)
    col = torch.where(known, col, 0.0)
    return col if as_tensor else col.numpy()


def flow_to_color(flow: np.ndarray, max_norm: float | None = None) -> np.ndarray:
    """(2, H, W) flow -> (H, W, 3) uint8 RGB Middlebury picture; ``max_norm`` defaults to the
    largest finite magnitude in ``flow`` (as Middlebury's tool does)."""
    flow = np.asarray(flow, dtype=np.float32)
    if flow.ndim != 3 or flow.shape[0] != 2:
        raise InputError(f"flow_to_color: expected flow (2,H,W), got {flow.shape}")
    if max_norm is None:
        rad = np.sqrt((flow ** 2).sum(0))
        rad = rad[np.isfinite(rad)]
        max_norm = max(float(rad.max()) if rad.size else 0.0, 1e-9)
    col = flow_to_color_batch(flow[None], max_norm)[0]
    return np.floor(255 * col).astype(np.uint8).transpose(1, 2, 0)
