"""Dense optical flow: one entry point, `compute_flow`, over the methods in `METHODS`.

- ``bf``: Brox et al. 2004 as OpenCV's CUDA BroxOpticalFlow computes it (`brox.py`), torch on CUDA,
  a numba kernel on CPU;
- ``dis``, ``farneback``: OpenCV's CPU methods (`classic.py`);
- ``flownet``: FlowNetS/C from a checkpoint (`flownet/`).

Heavy modules (torch, cv2) are imported when a method runs, so listing `METHODS` is cheap.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InputError

METHODS = ("bf", "dis", "farneback", "flownet")
DEFAULT_BATCH_SIZE = 32


def to_grey(frames: np.ndarray) -> np.ndarray:
    """(B, H, W, 3) RGB or (B, H, W) uint8 -> (B, H, W) uint8 grey with OpenCV's luma (cvtColor RGB2GRAY)."""
    if frames.ndim == 3:
        return frames
    import cv2

    b, h, w, _ = frames.shape
    return cv2.cvtColor(np.ascontiguousarray(frames).reshape(b * h, w, 3), cv2.COLOR_RGB2GRAY).reshape(b, h, w)


def compute_flow(first: np.ndarray, second: np.ndarray, method: str = "bf", *, device=None,
                 batch_size: int | None = None, **params) -> np.ndarray:
    """Flow from each frame of ``first`` to the same index of ``second``.

    first, second: uint8 (B, H, W) grey or (B, H, W, 3) RGB batches of one shape.
    Returns (B, 2, H, W) float32 flow in pixels, u (right) then v (down).
    method: one of METHODS. params go to the method:
      bf: ``preset`` ("pipeline" (default), "opencv" or a BroxParams), ``backend`` ("auto", "torch",
          "numba") and any BroxParams field as an override (``alpha=0.3``);
      dis: ``preset`` ("medium" (default), "fast", "ultrafast");
      farneback: cv2.calcOpticalFlowFarneback's keywords;
      flownet: ``checkpoint`` (required) and flownet_flow's keywords.
    device: torch device for bf and flownet (default CUDA if available, else CPU).
    batch_size: pairs per call of the method (default 32), to bound memory.
    Raises InputError on bad input or a non-finite result, ValueError on an unknown method.
    """
    if method not in METHODS:
        raise ValueError(f"unknown flow method {method!r}; choose one of {', '.join(METHODS)}")
    first, second = _check_frames(first, second)
    size = batch_size or DEFAULT_BATCH_SIZE
    if size < 1:
        raise InputError(f"compute_flow: batch_size must be >= 1, got {batch_size}")
    run = _method(method, device, params)
    flow = np.concatenate([run(first[i:i + size], second[i:i + size]) for i in range(0, len(first), size)])
    if not np.isfinite(flow).all():
        raise InputError(f"compute_flow: method {method!r} produced NaN/inf flow "
                         f"({int((~np.isfinite(flow)).sum())} values)")
    return flow.astype(np.float32, copy=False)


def _check_frames(first, second) -> tuple[np.ndarray, np.ndarray]:
    first, second = np.asarray(first), np.asarray(second)
    for name, frames in (("first", first), ("second", second)):
        if frames.dtype != np.uint8:
            raise InputError(f"compute_flow: {name} frames must be uint8, got {frames.dtype}")
        if not (frames.ndim == 3 or (frames.ndim == 4 and frames.shape[-1] == 3)):
            raise InputError(f"compute_flow: {name} frames must be (B,H,W) or (B,H,W,3), got {frames.shape}")
    if first.shape != second.shape:
        raise InputError(f"compute_flow: frame batches differ in shape: {first.shape} vs {second.shape}")
    if first.shape[0] == 0:
        raise InputError("compute_flow: empty frame batch")
    return first, second


def _method(method: str, device, params: dict):
    """A function (first, second) -> (B, 2, H, W) flow for one chunk of uint8 frames."""
    if method == "bf":
        import torch

        from .brox import brox_flow, brox_params

        settings = brox_params(params.pop("preset", "pipeline"), **{k: v for k, v in params.items() if k != "backend"})
        backend = params.get("backend", "auto")
        dev = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")

        def run(a, b):
            grey = [torch.from_numpy(to_grey(x)).to(dev, torch.float32) / 255.0 for x in (a, b)]
            return brox_flow(*grey, settings, backend=backend).cpu().numpy()

        return run
    if method == "dis":
        from .classic import dis_flow

        return lambda a, b: dis_flow(to_grey(a), to_grey(b), **params)
    if method == "farneback":
        from .classic import farneback_flow

        return lambda a, b: farneback_flow(to_grey(a), to_grey(b), **params)
    from .flownet import flownet_flow  # method == "flownet"

    return lambda a, b: flownet_flow(a, b, device=device, **params)
