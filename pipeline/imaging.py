"""Image operations shared by the frame stores and the synthetic pairs: resizing."""

from __future__ import annotations

import numpy as np


def resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, C) uint8 -> (height, width, C) with area interpolation (anti-aliased downsizing)."""
    import cv2

    out = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    return out.reshape(height, width, image.shape[2])
