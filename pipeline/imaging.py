"""Image operations shared by the frame stores, the synthetic pairs and the flow methods: resizing, grey."""

from __future__ import annotations

import numpy as np


def resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, C) uint8 -> (height, width, C) with area interpolation (anti-aliased downsizing)."""
    import cv2

    out = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    return out.reshape(height, width, image.shape[2])


def to_grey(frames: np.ndarray) -> np.ndarray:
    """(B, H, W, 3) RGB or (B, H, W) uint8 -> (B, H, W) uint8 grey with OpenCV's luma (cvtColor RGB2GRAY)."""
    if frames.ndim == 3:
        return frames
    import cv2

    b, h, w, _ = frames.shape
    return cv2.cvtColor(np.ascontiguousarray(frames).reshape(b * h, w, 3), cv2.COLOR_RGB2GRAY).reshape(b, h, w)
