"""Cast shadows of the sun: an orthographic shadow map around the camera, rebuilt for every frame.

The map is a square grid of SHADOW_SIZE x SHADOW_SIZE texels of SHADOW_TEXEL metres in the plane
perpendicular to the sunlight, centred SHADOW_AHEAD metres in front of the camera. Each texel holds the
distance along the light at which a ray from the sun first hits a box, cylinder or sphere (the road is a
receiver only). A surface point is lit when its own distance is not behind the map's by more than
SHADOW_BIAS; the four texels around it are compared and blended bilinearly (percentage-closer
filtering), which gives shadow edges a penumbra of about one texel; over the outer SHADOW_FADE texels
the shadows fade out, so the map's edge shows no line. The grid is fixed in the world (its centre
snapped to whole texels), so a static shadow is the same in every frame: shadows move in the images
exactly as the surfaces they fall on, and the exact flow from depth and poses stays exact. A drive
rebuilds its map only when the camera has moved REFRESH_M or turned REFRESH_DEG from where it was
built (`SunShadow.serves`): a map serves the frames in between unchanged.

frame (13,) float64: centre (3), e1 (3), e2 (3), light direction s (3, unit, from the sun), texel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.datasets.synthetic.primitives import fast, hit, object_corners

SHADOW_TEXEL = 0.2  # m
SHADOW_SIZE = 640  # texels a side: 128 m
SHADOW_AHEAD = 40.0  # m from the camera to the map's centre, along its horizontal heading
SHADOW_BACK = 300.0  # m from the map plane back towards the sun where the light's rays start
SHADOW_BIAS = 0.15  # m
SHADOW_FADE = 64  # texels
REFRESH_M, REFRESH_DEG = 8.0, 15.0


@dataclass(frozen=True)
class SunShadow:
    """One shadow map: its frame (13,), texels (SHADOW_SIZE, SHADOW_SIZE) and the camera it was built for."""

    frame: np.ndarray
    texels: np.ndarray
    origin: np.ndarray
    heading: np.ndarray

    def serves(self, origin: np.ndarray, heading: np.ndarray) -> bool:
        """Whether a camera at `origin` facing `heading` (3,) is close enough to use this map."""
        cos = float(heading @ self.heading) / max(float(np.linalg.norm(heading) * np.linalg.norm(self.heading)), 1e-12)
        return (float(np.linalg.norm(origin - self.origin)) <= REFRESH_M
                and cos >= math.cos(math.radians(REFRESH_DEG)))


def sun_shadow(sun: np.ndarray, origin: np.ndarray, heading: np.ndarray, boxes: np.ndarray, cylinders: np.ndarray,
               spheres: np.ndarray) -> SunShadow:
    """The shadow map of the world's objects for a camera at `origin` facing `heading` (see sun_frame)."""
    frame = sun_frame(sun, origin, heading)
    texels = np.empty((SHADOW_SIZE, SHADOW_SIZE))
    shadow_map(frame, boxes, cylinders, spheres, texels, np.empty((8, 3)))
    return SunShadow(frame, texels, np.array(origin, np.float64), np.array(heading, np.float64))


def sun_frame(sun: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """The map's frame (13,) for the unit vector `sun` towards the sun, a camera at `origin` (3,) facing
    `heading` (3,): a basis e1, e2 across the light and the light's direction s = -sun."""
    s = -np.asarray(sun, np.float64) / np.linalg.norm(sun)
    e1 = np.cross([0.0, 1.0, 0.0], s)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1)
    forward = np.array([heading[0], 0.0, heading[2]])
    centre = np.asarray(origin, np.float64) + SHADOW_AHEAD * forward / max(np.linalg.norm(forward), 1e-12)
    a, b = (np.round(centre @ e / SHADOW_TEXEL) * SHADOW_TEXEL for e in (e1, e2))
    centre = a * e1 + b * e2 + (centre @ s) * s
    return np.concatenate([centre, e1, e2, s, [SHADOW_TEXEL]])


@fast
def _texel_coords(frame, x, y, z):
    """(column, row, distance along the light) of world point (x, y, z) in the map of `frame`."""
    rx, ry, rz = x - frame[0], y - frame[1], z - frame[2]
    half = 0.5 * SHADOW_SIZE
    a = (rx * frame[3] + ry * frame[4] + rz * frame[5]) / frame[12] + half
    b = (rx * frame[6] + ry * frame[7] + rz * frame[8]) / frame[12] + half
    return a, b, rx * frame[9] + ry * frame[10] + rz * frame[11] + SHADOW_BACK


@fast
def shadow_map(frame, boxes, cylinders, spheres, out, corners):
    """Fill `out` (SHADOW_SIZE, SHADOW_SIZE) with each texel's first-hit distance along the light (inf: none).

    corners: (8, 3) float64 work space.
    """
    n = out.shape[0]
    for j in range(n):
        for i in range(n):
            out[j, i] = np.inf
    texel = frame[12]
    for k in range(boxes.shape[0] + cylinders.shape[0] + spheres.shape[0]):
        object_corners(corners, k, boxes, cylinders, spheres)
        a0, a1, b0, b1 = np.inf, -np.inf, np.inf, -np.inf
        for c in range(8):
            a, b, _ = _texel_coords(frame, corners[c, 0], corners[c, 1], corners[c, 2])
            a0, a1, b0, b1 = min(a0, a), max(a1, a), min(b0, b), max(b1, b)
        i0, i1 = max(int(math.floor(a0)), 0), min(int(math.ceil(a1)), n - 1)
        j0, j1 = max(int(math.floor(b0)), 0), min(int(math.ceil(b1)), n - 1)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                da, db = (i + 0.5 - 0.5 * n) * texel, (j + 0.5 - 0.5 * n) * texel
                ox = frame[0] + da * frame[3] + db * frame[6] - SHADOW_BACK * frame[9]
                oy = frame[1] + da * frame[4] + db * frame[7] - SHADOW_BACK * frame[10]
                oz = frame[2] + da * frame[5] + db * frame[8] - SHADOW_BACK * frame[11]
                t, _ = hit(k, ox, oy, oz, frame[9], frame[10], frame[11], boxes, cylinders, spheres)
                if t < out[j, i]:
                    out[j, i] = t


@fast
def sunlit(frame, shadow, x, y, z):
    """Fraction of sunlight reaching world point (x, y, z), in [0, 1]: 1 outside the map."""
    a, b, dist = _texel_coords(frame, x, y, z)
    n = shadow.shape[0]
    a, b = a - 0.5, b - 0.5
    i0, j0 = int(math.floor(a)), int(math.floor(b))
    if i0 < 0 or j0 < 0 or i0 + 1 >= n or j0 + 1 >= n:
        return 1.0
    strength = min(min(a, b, n - 1 - a, n - 1 - b) / SHADOW_FADE, 1.0)
    wa, wb = a - i0, b - j0
    lit = 0.0
    for dj in range(2):
        for di in range(2):
            if dist <= shadow[j0 + dj, i0 + di] + SHADOW_BIAS:
                lit += (wa if di else 1.0 - wa) * (wb if dj else 1.0 - wb)
    return 1.0 - strength * (1.0 - lit)
