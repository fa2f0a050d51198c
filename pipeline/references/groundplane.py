"""Metric scale for monocular VO from the road plane and the known camera height (VISO2-M's idea).

A monocular two-view motion is known up to scale: with the baseline set to 1 the triangulated
road lies at some height ``d`` below the camera. The camera's true height ``h`` then gives the
metric scale ``h / d``. Road points are the inliers that project into the lower image region
and lie below the camera. Only ``d`` is fitted per frame pair, as in VISO2-M: the densest band
of the points' heights along the road normal of the camera's pitch. The pitch is taken as the
camera's mount, fixed over a drive, and measured over it: the median pitch of the free 3-D planes
(RANSAC over point triples, normal near the camera's y axis) of the pairs with enough road points,
a prior until `pitch_warmup` of them are in (`RoadPitch`); the pitch's shake about the mount
(braking, the road) stays in each pair's height. Fitting the free plane's
``d`` per pair instead (the earlier scale) was worse on the synthetic training and validation
drives: scales a factor 3-5 off in a tenth of the pairs, point triples of 15-30 noisy road points
tilting the plane over; its d2 runs failed where no pair had 15 road points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class GroundOptions:
    """Tunables of the road fits.

    min_row: road candidates project below ``cy + min_row * (H - cy)``.
    min_parallax_deg: drop points whose two viewing rays meet at a smaller angle (depth noise).
    tolerance: inlier band around the road, a fraction of its height (height fit: relative, as a
    triangulated height's noise grows with its distance) or of the candidates' median y (3-D plane).
    min_points: fewer road candidates, or fewer in the height fit's band, and no scale is returned.
    min_inlier_fraction: a smaller share of the candidates in the band (height fit, 3-D plane): no fit.
    pitch_deg: the prior of the camera's downward pitch to the road (KITTI's: about 1 deg, the median
    vertical / forward step of its ground truth, -0.018), used until `pitch_warmup` pairs measured it.
    pitch_min_points: 3-D planes with fewer inliers measure no pitch. max_tilt_deg / iterations: the
    3-D plane's normal within this angle of the camera's y axis, RANSAC hypotheses.
    """

    min_row: float = 0.15
    min_parallax_deg: float = 0.3
    tolerance: float = 0.1
    min_points: int = 8
    min_inlier_fraction: float = 0.3
    pitch_deg: float = 1.0
    pitch_warmup: int = 10
    pitch_min_points: int = 25
    max_tilt_deg: float = 15.0
    iterations: int = 200


def road_normal(pitch_deg: float) -> np.ndarray:
    """The road's unit normal (3,), pointing down, in the frame of a camera pitched down by `pitch_deg`."""
    pitch = np.radians(pitch_deg)
    return np.array([0.0, np.cos(pitch), np.sin(pitch)])


def normal_pitch_deg(normal: np.ndarray) -> float:
    """The camera pitch (deg, down positive) whose `road_normal` has the y-z direction of `normal`."""
    return float(np.degrees(np.arctan2(normal[2], normal[1])))


@dataclass
class RoadPitch:
    """The camera's pitch over a drive: the prior until `warmup` pairs measured it, then their median."""

    prior_deg: float
    warmup: int
    measured: list[float] = field(default_factory=list)

    @property
    def deg(self) -> float:
        return float(np.median(self.measured)) if len(self.measured) >= self.warmup else self.prior_deg


def triangulate(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points (M, 3) in the first camera from pixel pairs p0, p1 (M, 2) and x1 = R x0 + t."""
    proj0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    proj1 = K @ np.hstack([R, t.reshape(3, 1)])
    hom = cv2.triangulatePoints(proj0, proj1, p0.T.astype(np.float64), p1.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (hom[:3] / hom[3]).T


def fit_plane(points: np.ndarray, options: GroundOptions, rng: np.random.Generator) -> tuple[np.ndarray, float, int] | None:
    """RANSAC plane ``n . X = d`` (n unit, d > 0, n within `max_tilt_deg` of +y) through (M, 3) points.

    Returns (n, d, inlier count) after a least-squares refit on the inliers, or None when fewer than
    `pitch_min_points` (or `min_inlier_fraction`) support the best hypothesis.
    """
    if len(points) < max(3, options.pitch_min_points):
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
    if inliers.sum() < options.pitch_min_points or inliers.mean() < options.min_inlier_fraction:
        return None
    centre = points[inliers].mean(axis=0)
    normal = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][-1]
    normal *= np.sign(normal[1] + 1e-300)
    dist = float(normal @ centre)
    if dist <= 0 or normal[1] < np.cos(np.radians(options.max_tilt_deg)):
        return None
    return normal, dist, int(inliers.sum())


def fit_road_height(points: np.ndarray, pitch_deg: float, options: GroundOptions) -> tuple[float, int] | None:
    """The road's distance ``d`` below the camera (n . X = d, n = `road_normal(pitch_deg)`) through (M, 3) points.

    Every point's height h = n . X (those above the camera dropped); the road is the densest band [c (1 - tolerance), c (1 + tolerance)]
    over the candidate heights c, and d the median height in it. Returns (d, inlier count), or None
    when the band holds fewer than `min_points` points or `min_inlier_fraction` of them.
    """
    heights = points @ road_normal(pitch_deg)
    heights = heights[heights > 0]  # above the camera: no road
    if len(heights) < max(3, options.min_points):
        return None
    ordered = np.sort(heights)
    counts = (np.searchsorted(ordered, ordered * (1 + options.tolerance), side="right")
              - np.searchsorted(ordered, ordered * (1 - options.tolerance)))
    centre = ordered[int(np.argmax(counts))]
    inliers = np.abs(heights - centre) <= options.tolerance * centre
    if inliers.sum() < options.min_points or inliers.mean() < options.min_inlier_fraction:
        return None
    return float(np.median(heights[inliers])), int(inliers.sum())


def ground_scale(
    p0: np.ndarray,
    p1: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    image_height: int,
    camera_height: float,
    options: GroundOptions,
    pitch: RoadPitch,
    rng: np.random.Generator,
) -> tuple[float, int] | None:
    """Metric length of the unit translation ``t`` (x1 = R x0 + t) and the road inlier count.

    p0, p1: (M, 2) essential-matrix inlier pixels of the two frames. A 3-D plane through enough road
    points adds its pitch to `pitch`; the height is fitted along the normal of its current pitch.
    None when the height fit is poor.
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
    points = points[keep]
    plane = fit_plane(points, options, rng)
    if plane is not None:
        pitch.measured.append(normal_pitch_deg(plane[0]))
    fit = fit_road_height(points, pitch.deg, options)
    if fit is None:
        return None
    dist, count = fit
    return camera_height / dist, count
