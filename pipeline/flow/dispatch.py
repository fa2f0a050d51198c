"""`compute_flow`: dense flow of frame batches by any registered method (`pipeline.flow.METHODS`).

A method runs as its home module's ``make_flow(method, device, params)`` makes it: a function
(first, second) -> (B, 2, H, W) flow for one batch of uint8 frames; the home is imported here, when
the method first runs.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module

import numpy as np

from pipeline.errors import InputError
from pipeline.flow import METHODS

DEFAULT_BATCH_SIZE = 32
Pairs = Callable[[np.ndarray, np.ndarray], np.ndarray]  # uint8 (B, H, W[, 3]) x 2 -> (B, 2, H, W) float32


def compute_flow(first: np.ndarray, second: np.ndarray, method: str = "bf", *, device=None,
                 batch_size: int | None = None, **params) -> np.ndarray:
    """Flow from each frame of ``first`` to the same index of ``second``.

    first, second: uint8 (B, H, W) grey or (B, H, W, 3) RGB batches of one shape.
    Returns (B, 2, H, W) float32 flow in pixels, u (right) then v (down).
    method: a name in METHODS. params go to the method:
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
    record = METHODS[method]
    run = import_module(f"pipeline.flow.{record.home}").make_flow(method, device, params)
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
