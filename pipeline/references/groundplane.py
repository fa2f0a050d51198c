"""Metric scale for monocular VO from the road plane and the known camera height (VISO2-M's idea).

A monocular two-view motion is known up to scale: with the baseline set to 1 the triangulated
road lies at some height ``d`` below the camera. The camera's true height ``h`` then gives the
metric scale ``h / d``. Road points are the inliers that project into the lower image region
and lie below the camera; the plane is fitted by RANSAC with its normal kept near the camera's
down axis (y), so that kerbs, car sides and walls do not pull it over.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class GroundOptions:
    """Tunables of the road-plane fit.

    min_row: road candidates project below ``cy + min_row * (H - cy)``.
    min_parallax_deg: drop points whose two viewing rays meet at a smaller angle (depth noise).
    max_tilt_deg: plane normals further than this from the camera's y axis are not the road.
    tolerance: inlier band around the plane, as a fraction of the candidates' median height.
    min_points / min_inlier_fraction: below either the fit is "poor" and no scale is returned.
    """

    min_row: float = 0.15
    min_parallax_deg: float = 0.3
    max_tilt_deg: float = 15.0
    tolerance: float = 0.1
    iterations: int = 200
    min_points: int = 15
    min_inlier_fraction: float = 0.3


def triangulate(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points (M, 3) in the first camera from pixel pairs p0, p1 (M, 2) and x1 = R x0 + t."""
    proj0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    proj1 = K @ np.hstack([R, t.reshape(3, 1)])
    hom = cv2.triangulatePoints(proj0, proj1, p0.T.astype(np.float64), p1.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (hom[:3] / hom[3]).T


def fit_plane(points: np.ndarray, options: GroundOptions, rng: np.random.Generator) -> tuple[np.ndarray, float, int] | None:
    """RANSAC plane ``n . X = d`` (n unit, d > 0, n near +y) through (M, 3) points.

    Returns (n, d, inlier count) after a least-squares refit on the inliers, or None when no
    hypothesis has enough support.
    """
    if len(points) < max(3, options.min_points):
        return None
    triples = rng.integers(0, len(points), size=(options.iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    valid = norms > 1e-12
    normals[valid] /= norms[valid, None]
    normals *= np.sign(normals[:, 1:2] + 1e-300)  # orient towards +y (down)
    dists = np.einsum("ij,ij->i", normals, a)
    valid &= (normals[:, 1] > np.cos(np.radians(options.max_tilt_deg))) & (dists > 0)
    if not valid.any():
        return None
    normals, dists = normals[valid], dists[valid]
    # One band for all hypotheses (a band growing with d would favour planes further away).
    band = options.tolerance * float(np.median(points[:, 1]))
    residual = np.abs(points @ normals.T - dists)  # (M, hypotheses)
    best = int(np.argmax((residual < band).sum(axis=0)))
    inliers = residual[:, best] < band
    if inliers.sum() < options.min_points or inliers.mean() < options.min_inlier_fraction:
        return None
    centre = points[inliers].mean(axis=0)
    normal = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][-1]
    normal *= np.sign(normal[1] + 1e-300)
    dist = float(normal @ centre)
    if dist <= 0 or normal[1] < np.cos(np.radians(options.max_tilt_deg)):
        return None
    return normal, dist, int(inliers.sum())


def ground_scale(
    p0: np.ndarray,
    p1: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    image_height: int,
    camera_height: float,
    options: GroundOptions,
    rng: np.random.Generator,
) -> tuple[float, int] | None:
    """Metric length of the unit translation ``t`` (x1 = R x0 + t) and the road inlier count.

    p0, p1: (M, 2) essential-matrix inlier pixels of the two frames. None when the road fit is poor.
    """
    t = t.reshape(3) / np.linalg.norm(t)
    cy = K[1, 2]
    low = p0[:, 1] > cy + options.min_row * (image_height - cy)
    if low.sum() < options.min_points:
        return None
    points = triangulate(p0[low], p1[low], K, R, t)
    centre1 = -R.T @ t  # second camera centre in the first camera
    ray0 = points / np.linalg.norm(points, axis=1, keepdims=True)
    ray1 = points - centre1
    ray1 /= np.linalg.norm(ray1, axis=1, keepdims=True)
    parallax = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ray0, ray1), -1.0, 1.0)))
    depth1 = (points @ R.T + t)[:, 2]
    keep = np.isfinite(points).all(axis=1) & (points[:, 2] > 0) & (depth1 > 0) & (points[:, 1] > 0)
    keep &= parallax > options.min_parallax_deg
    fit = fit_plane(points[keep], options, rng)
    if fit is None:
        return None
    _, dist, count = fit
    return camera_height / dist, count
