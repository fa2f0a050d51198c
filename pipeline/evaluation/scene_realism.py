"""Does a world look and flow like KITTI? Image statistics and flow errors, with and without flow ground truth.

Images are 8-bit grey ``I`` (H, W) (colour frames are reduced with OpenCV's luma weights). Per image:

* ``mean``, ``std``: of the grey levels; ``saturated_pct``: pixels at 250 or above; ``dark_pct``: at 5 or below;
* ``gradient_p50`` / ``gradient_p90``: percentiles of the Sobel gradient magnitude ``|grad I|`` (grey levels a
  pixel, the 3x3 kernels divided by 8);
* ``noise``: Immerkaer's estimate of the noise std, ``sqrt(pi / 2) / 6 * mean |I * L|`` over the interior
  with the Laplacian difference kernel ``L = [[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` (texture adds to it:
  compare it between worlds, not with a sensor's datasheet).

A flow field ``f`` (2, H, W) from frame i to frame j, in pixels, with the true relative pose of the two
cameras ``inv(P_i) P_j = [R | t]`` (camera j's points in camera i: ``X_i = R X_j + t``) and intrinsics K:

* ``epe``: the mean end-point error ``|f - f_gt|`` over the pixels where the exact flow is valid (the synthetic
  world only);
* ``sampson``: the median over pixels of the Sampson distance of the match ``x_i -> x_j = x_i + f`` to the
  epipolar geometry of the true motion, ``F = K^-T [t]x R K^-1`` and
  ``d = |x_i^T F x_j| / sqrt((F x_j)_1^2 + (F x_j)_2^2 + (F^T x_i)_1^2 + (F^T x_i)_2^2)`` (pixels; a
  correct match on a static scene has 0 whatever its depth, so this needs no flow ground truth);
* ``photometric``: the mean ``|I_i(x) - I_j(x + f)|`` (bilinear) over the pixels whose match lands inside
  frame j (grey levels; the sensor's noise sets its floor).

Pairs whose baseline is under MIN_BASELINE_M have no usable epipolar geometry and give no ``sampson``.
"""

from __future__ import annotations

import numpy as np

from pipeline.imaging import to_grey

MIN_BASELINE_M = 0.2
IMAGE_FIGURES = ("mean", "std", "saturated_pct", "dark_pct", "gradient_p50", "gradient_p90", "noise")
LAPLACIAN = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def grey(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 grey levels of an (H, W), (H, W, 1) or (H, W, 3) RGB uint8 image (`imaging.to_grey`)."""
    image = np.asarray(image)
    colour = image.ndim == 3 and image.shape[2] == 3
    return to_grey(image[None] if colour else image.reshape(1, *image.shape[:2]))[0].astype(np.float32)


def image_figures(image: np.ndarray) -> dict[str, float]:
    """The IMAGE_FIGURES of one image (see the module docstring)."""
    import cv2

    g = grey(image)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    magnitude = np.hypot(gx, gy)
    laplace = cv2.filter2D(g, -1, LAPLACIAN)[1:-1, 1:-1]
    return {"mean": float(g.mean()), "std": float(g.std()), "saturated_pct": 100.0 * float((g >= 250).mean()),
            "dark_pct": 100.0 * float((g <= 5).mean()), "gradient_p50": float(np.percentile(magnitude, 50)),
            "gradient_p90": float(np.percentile(magnitude, 90)),
            "noise": float(np.sqrt(np.pi / 2) / 6.0 * np.abs(laplace).mean())}


def endpoint_error(flow: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> float:
    """Mean |flow - truth| (pixels) over `valid` (H, W); flow, truth (2, H, W)."""
    return float(np.linalg.norm(flow - truth, axis=0)[valid].mean())


def fundamental(K: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """F (3, 3) with x_i^T F x_j = 0 for the motion `relative` = inv(P_i) P_j (4, 4) and intrinsics K."""
    R, t = relative[:3, :3], relative[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    K_inv = np.linalg.inv(K)
    return K_inv.T @ tx @ R @ K_inv


def sampson_error(flow: np.ndarray, K: np.ndarray, relative: np.ndarray,
                  valid: np.ndarray | None = None) -> float | None:
    """Median Sampson distance (pixels) of the flow's matches (those in `valid` (H, W), default all) to the
    true epipolar geometry; None when the baseline is under MIN_BASELINE_M."""
    if np.linalg.norm(relative[:3, 3]) < MIN_BASELINE_M:
        return None
    _, h, w = flow.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    first = np.stack([u, v, np.ones_like(u)]).reshape(3, -1)
    second = np.stack([u + flow[0], v + flow[1], np.ones_like(u)]).reshape(3, -1)
    F = fundamental(K, relative)
    F_second, Ft_first = F @ second, F.T @ first
    residual = np.einsum("ik,ik->k", first, F_second)
    norm = np.sqrt(F_second[0] ** 2 + F_second[1] ** 2 + Ft_first[0] ** 2 + Ft_first[1] ** 2)
    distance = np.abs(residual) / np.maximum(norm, 1e-12)
    return float(np.median(distance if valid is None else distance[valid.ravel()]))


def photometric_error(first: np.ndarray, second: np.ndarray, flow: np.ndarray,
                      valid: np.ndarray | None = None) -> float:
    """Mean |I_first(x) - I_second(x + flow)| (grey levels, bilinear) where the match lands inside `second`
    (and in `valid` (H, W) when given)."""
    import cv2

    a, b = grey(first), grey(second)
    h, w = a.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x, y = u + flow[0].astype(np.float32), v + flow[1].astype(np.float32)
    warped = cv2.remap(b, x, y, cv2.INTER_LINEAR)
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    if valid is not None:
        inside &= valid
    return float(np.abs(warped - a)[inside].mean())
