"""OpenCV's CPU flow methods as fast baselines: DIS (medium preset) and Farneback.

Both take grey uint8 batches (B, H, W) and return (B, 2, H, W) float32 flow in pixels, first -> second.
"""

from __future__ import annotations

import cv2
import numpy as np

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}

# cv2.calcOpticalFlowFarneback's commonly used settings (OpenCV's sample values)
FARNEBACK_DEFAULTS = {"pyr_scale": 0.5, "levels": 3, "winsize": 15, "iterations": 3, "poly_n": 5,
                      "poly_sigma": 1.2, "flags": 0}


def dis_flow(first: np.ndarray, second: np.ndarray, preset: str = "medium") -> np.ndarray:
    """DIS flow (Kroeger et al. 2016) with one of OpenCV's presets."""
    if preset not in DIS_PRESETS:
        raise ValueError(f"unknown DIS preset {preset!r}; choose one of {', '.join(DIS_PRESETS)}")
    dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
    return np.stack([dis.calc(a, b, None).transpose(2, 0, 1) for a, b in zip(first, second)])


def farneback_flow(first: np.ndarray, second: np.ndarray, **params) -> np.ndarray:
    """Farneback (2003) polynomial-expansion flow; ``params`` override FARNEBACK_DEFAULTS."""
    unknown = set(params) - set(FARNEBACK_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown Farneback parameters {sorted(unknown)}; known: {sorted(FARNEBACK_DEFAULTS)}")
    settings = {**FARNEBACK_DEFAULTS, **params}
    return np.stack([cv2.calcOpticalFlowFarneback(a, b, None, **settings).transpose(2, 0, 1)
                     for a, b in zip(first, second)])


def make_flow(method: str, device, params: dict):
    """The registry's factory (`pipeline.flow.METHODS`): ``dis`` or ``farneback`` of uint8 batches (grey;
    RGB converted), on the CPU whatever `device` says."""
    from pipeline.imaging import to_grey

    flow = {"dis": dis_flow, "farneback": farneback_flow}[method]
    return lambda a, b: flow(to_grey(a), to_grey(b), **params)
