"""FlyingChairs-like image pairs with exact ground-truth flow.

A textured background and a few textured, randomly shaped objects, each moved by its own random
affine motion (as in Dosovitskiy et al. 2015, with procedural textures instead of chair renders).
Every layer is drawn by backward-warping its texture through its placement in the frame, so the
forward flow of a pixel of the first frame is exactly ``D(p) - p`` for the motion D of the layer
that is on top at p. Pixels occluded in the second frame keep the flow of their layer, as in
FlyingChairs.
"""

import cv2
import numpy as np


def _texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random colour texture, float32 (H, W, 3) in 0..255: noise octaves from fine to coarse."""
    image = np.zeros((height, width, 3), np.float32)
    for cell in (1, 2, 4, 8, 16, 32):
        grid = rng.random((height // cell + 2, width // cell + 2, 3), dtype=np.float32)
        layer = cv2.resize(grid, None, fx=cell, fy=cell, interpolation=cv2.INTER_CUBIC)[:height, :width]
        image += rng.uniform(0.2, 1.0) * layer
    image -= image.min()
    image *= rng.uniform(120, 255) / max(float(image.max()), 1e-6)
    return image + rng.uniform(0, 255 - image.max())


def _shape_mask(rng: np.random.Generator, size: int) -> np.ndarray:
    """A random star-shaped polygon filling most of a (size, size) float32 mask."""
    n = int(rng.integers(5, 13))
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = rng.uniform(0.25, 0.5, n) * size
    points = np.stack([size / 2 + radii * np.cos(angles), size / 2 + radii * np.sin(angles)], axis=1)
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(points).astype(np.int32)], 1)
    return mask.astype(np.float32)


def _affine(angle: float, scale: float, tx: float, ty: float, cx: float, cy: float) -> np.ndarray:
    """3x3 map: rotate by angle and scale about (cx, cy), then translate by (tx, ty)."""
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    return np.array([[c, -s, cx + tx - c * cx + s * cy], [s, c, cy + ty - s * cx - c * cy], [0, 0, 1]])


def _sample(image: np.ndarray, to_image: np.ndarray, grid: np.ndarray, border: int) -> np.ndarray:
    """Backward-warp: value of ``image`` at ``inv(to_image) @ p`` for each frame pixel p."""
    src = np.einsum("ij,jhw->ihw", np.linalg.inv(to_image)[:2], grid).astype(np.float32)
    return cv2.remap(image, src[0], src[1], cv2.INTER_LINEAR, borderMode=border)


def _random_motion(rng: np.random.Generator, extent: float, cx: float, cy: float, strength: float) -> np.ndarray:
    return _affine(
        angle=np.deg2rad(rng.normal(0, 3 * strength)),
        scale=float(np.exp(rng.normal(0, 0.03 * strength))),
        tx=rng.normal(0, 0.04 * strength * extent),
        ty=rng.normal(0, 0.04 * strength * extent),
        cx=cx,
        cy=cy,
    )


def render_chairs_pair(
    rng: np.random.Generator, height: int, width: int, objects: tuple[int, int] = (2, 7)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pair: (img1 uint8 (H, W, 3), img2 uint8 (H, W, 3), flow float32 (2, H, W)).

    Flow is first -> second in pixels, u then v; exact by construction. Deterministic for the
    state of ``rng``. ``objects``: range of the number of objects (low inclusive, high exclusive).
    """
    extent = float(max(height, width))
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    grid = np.stack([xs, ys, np.ones_like(xs)])  # (3, H, W) homogeneous pixel coordinates

    # Background: a texture larger than the frame, placed with a margin, moved as a whole.
    margin = int(0.25 * extent)
    background = _texture(rng, height + 2 * margin, width + 2 * margin)
    place = _affine(0, 1, -margin, -margin, 0, 0)
    motion = _random_motion(rng, extent, width / 2, height / 2, strength=1.0)
    layers = [(background, None, place, motion)]

    for _ in range(int(rng.integers(*objects))):
        size = int(rng.uniform(0.2, 0.6) * min(height, width)) + 4
        cx, cy = rng.uniform(0, width), rng.uniform(0, height)
        place = _affine(rng.uniform(0, 2 * np.pi), 1, cx - size / 2, cy - size / 2, size / 2, size / 2)
        motion = _random_motion(rng, extent, cx, cy, strength=2.0)
        layers.append((_texture(rng, size, size), _shape_mask(rng, size), place, motion))

    frames, top = [], np.zeros((height, width), np.int64)
    for index in (0, 1):
        image = np.zeros((height, width, 3), np.float32)
        for k, (texture, mask, place, motion) in enumerate(layers):
            to_image = place if index == 0 else motion @ place
            colour = _sample(texture, to_image, grid, cv2.BORDER_REFLECT_101)
            if mask is None:  # the background covers the whole frame
                inside = np.ones((height, width), bool)
            else:
                inside = _sample(mask, to_image, grid, cv2.BORDER_CONSTANT) > 0.5
            image[inside] = colour[inside]
            if index == 0:
                top[inside] = k
        frames.append(np.clip(np.round(image), 0, 255).astype(np.uint8))

    motions = np.stack([layer[3] for layer in layers])  # (L, 3, 3)
    moved = np.einsum("hwij,jhw->ihw", motions[top][..., :2, :], grid)
    flow = (moved - grid[:2]).astype(np.float32)
    return frames[0], frames[1], flow
