"""Procedural, tileable material textures with mip-maps, packed for the numba renderer.

Every texture is a periodic RGB tile of `TILE` x `TILE` texels in [0, 1] (linear albedo), made from
FFT-filtered noise (periodic by construction) plus drawn structure (paving joints, windows, bricks).
Each tile gets a full mip chain of 2x2 box averages, so the renderer can prefilter by footprint
(anti-aliasing keeps brightness constancy, which optical flow needs). All tiles are packed into one
flat float32 buffer; `TextureAtlas.offsets[m, level]` is where level `level` of material `m` starts.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

TILE = 512
LEVELS = int(np.log2(TILE)) + 1
TEXEL = 0.02  # metres per level-0 texel for surface materials

# Material ids (rows of the atlas).
ASPHALT, SIDEWALK, PLAZA, CURB, WALL, PAINT, GLASS, TYRE, POLE = range(9)
FACADE0 = 9
N_FACADES = 4
FOLIAGE, BARK = FACADE0 + N_FACADES, FACADE0 + N_FACADES + 1
N_MATERIALS = BARK + 1


@dataclass(frozen=True)
class TextureAtlas:
    """All materials of one sequence: flat texel buffer and per-(material, level) offsets.

    data: (sum of level sizes * 3,) float32, each level row-major (row, col, rgb).
    offsets: (N_MATERIALS, LEVELS) int64 start index of each level in `data`.
    """

    data: np.ndarray
    offsets: np.ndarray


@lru_cache(maxsize=4)
def _log_frequency(size: int) -> np.ndarray:
    """log of the radial frequency (cycles per tile) of each rfft2 coefficient, -inf at DC."""
    with np.errstate(divide="ignore"):
        return np.log(np.hypot(np.fft.fftfreq(size)[:, None] * size, np.fft.rfftfreq(size)[None, :] * size))


def periodic_noise(rng: np.random.Generator, size: int, beta: float, low: float = 1.0) -> np.ndarray:
    """(size, size) tileable noise with power spectrum ~ 1/f^beta (f >= low cycles/tile), zero mean, unit std.

    Drawn directly in the frequency domain (complex Gaussian coefficients), so one inverse FFT.
    """
    log_f = _log_frequency(size)
    amplitude = np.where(log_f >= np.log(low), np.exp(-0.5 * beta * log_f), 0.0)
    shape = log_f.shape
    spectrum = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) * amplitude
    field = np.fft.irfft2(spectrum, s=(size, size))
    return (field - field.mean()) / (field.std() + 1e-12)


def _grid_lines(size: int, period: int, width: int, offset: int = 0) -> np.ndarray:
    """(size,) 1 on `width` texels at the start of every `period` texels, else 0."""
    return (((np.arange(size) + offset) % period) < width).astype(np.float64)


def _tint(grey: np.ndarray, rgb: tuple[float, float, float]) -> np.ndarray:
    return grey[..., None] * np.asarray(rgb)[None, None, :]


def random_colour(rng: np.random.Generator, hue: float, saturation: tuple[float, float],
                  value: tuple[float, float]) -> tuple[float, float, float]:
    """An RGB colour around `hue` (0..1), with saturation and value drawn from the given ranges."""
    h = (hue + rng.normal(0.0, 0.04)) % 1.0
    return colorsys.hsv_to_rgb(h, rng.uniform(*saturation), rng.uniform(*value))


def _asphalt(rng: np.random.Generator, base: float) -> np.ndarray:
    fine = periodic_noise(rng, TILE, 0.6, low=8)
    grain = periodic_noise(rng, TILE, 1.6, low=2)
    patches = periodic_noise(rng, TILE, 3.0, low=1)
    speckle = (rng.random((TILE, TILE)) > 0.985) * rng.uniform(0.5, 1.0, (TILE, TILE))
    grey = base * (1.0 + 0.18 * fine + 0.12 * grain + 0.18 * patches) + 0.25 * speckle * base
    return _tint(np.clip(grey, 0.0, 1.0), (1.0, 1.0, 1.03))


def _paving(rng: np.random.Generator, colour: tuple, slab: int) -> np.ndarray:
    """Square slabs of `slab` texels with dark joints and per-slab brightness."""
    joints = np.maximum(_grid_lines(TILE, slab, 2)[:, None], _grid_lines(TILE, slab, 2)[None, :])
    n = TILE // slab
    per_slab = np.kron(rng.normal(0.0, 0.07, (n, n)), np.ones((slab, slab)))
    grey = 1.0 + 0.10 * periodic_noise(rng, TILE, 1.0, low=6) + per_slab + 0.08 * periodic_noise(rng, TILE, 2.5)
    grey = grey * (1.0 - 0.45 * joints)
    return np.clip(_tint(grey, colour), 0.0, 1.0)


def _stains(rng: np.random.Generator, colour: tuple, strength: float) -> np.ndarray:
    grey = 1.0 + strength * periodic_noise(rng, TILE, 2.2, low=1) + 0.08 * periodic_noise(rng, TILE, 0.8, low=16)
    return np.clip(_tint(grey, colour), 0.0, 1.0)


def _bricks(rng: np.random.Generator, colour: tuple) -> np.ndarray:
    """Running-bond bricks 16 x 4 texels (0.32 x 0.08 m) with mortar."""
    rows = np.arange(TILE)[:, None] // 4
    cols = (np.arange(TILE)[None, :] + 8 * (rows % 2)) // 16
    ids = (rows * 97 + cols * 31) % 1024
    per_brick = rng.normal(0.0, 0.10, 1024)[ids]
    mortar = np.maximum(_grid_lines(TILE, 4, 1)[:, None],
                        ((np.arange(TILE)[None, :] + 8 * (rows % 2)) % 16 < 1).astype(float))
    grey = 1.0 + per_brick + 0.07 * periodic_noise(rng, TILE, 1.2, low=8)
    out = _tint(grey, colour)
    return np.clip(out * (1 - mortar[..., None]) + mortar[..., None] * 0.75, 0.0, 1.0)


def _facade(rng: np.random.Generator, wall: tuple, glass: tuple) -> np.ndarray:
    """Wall (plaster or brick) with a grid of framed windows; tile = 3 or 4 floors x 3..5 bays."""
    base = _bricks(rng, wall) if rng.random() < 0.4 else _stains(rng, wall, 0.10)
    floors = int(rng.choice([3, 4]))
    bays = int(rng.choice([3, 4, 5]))
    fh, bw = TILE // floors, TILE // bays
    win_h = int(fh * rng.uniform(0.40, 0.62))
    win_w = int(bw * rng.uniform(0.35, 0.70))
    y0 = int((fh - win_h) * rng.uniform(0.4, 0.6))
    x0 = (bw - win_w) // 2
    rows = np.arange(TILE) % fh
    cols = np.arange(TILE) % bw
    inside = ((rows >= y0) & (rows < y0 + win_h))[:, None] & ((cols >= x0) & (cols < x0 + win_w))[None, :]
    frame = ((rows >= y0 - 3) & (rows < y0 + win_h + 3))[:, None] & ((cols >= x0 - 3) & (cols < x0 + win_w + 3))[None, :]
    mullion = (np.abs(cols - (x0 + win_w // 2)) < 2)[None, :] | (np.abs(rows - (y0 + win_h // 3)) < 2)[:, None]
    # Each window gets its own reflection brightness and a vertical sky-reflection gradient.
    wid = (np.arange(TILE) // fh)[:, None] * 16 + (np.arange(TILE) // bw)[None, :]
    reflect = rng.uniform(0.55, 1.5, 256)[wid % 256]
    gradient = 1.0 - 0.5 * ((rows - y0) / max(win_h, 1)).clip(0, 1)[:, None]
    glass_img = _tint(reflect * gradient * (1.0 + 0.05 * periodic_noise(rng, TILE, 1.5, low=4)), glass)
    sill = np.array(colorsys.hsv_to_rgb(0.0, 0.0, rng.uniform(0.6, 0.9)))
    out = np.where(frame[..., None], sill, base)
    out = np.where((inside & ~mullion)[..., None], glass_img, out)
    return np.clip(out, 0.0, 1.0)


def _foliage(rng: np.random.Generator, colour: tuple) -> np.ndarray:
    """Leaf clusters: bright sunlit leaves around dark gaps, at the 5-20 cm scale of real crowns."""
    clusters = periodic_noise(rng, TILE, 1.2, low=12) + 0.6 * periodic_noise(rng, TILE, 2.5, low=2)
    leaves = 1.0 + 0.35 * periodic_noise(rng, TILE, 0.5, low=32)
    grey = np.where(clusters > -0.3, leaves * (1.0 + 0.25 * clusters), 0.25)
    return np.clip(_tint(grey, colour), 0.0, 1.0)


def _mips(tile: np.ndarray) -> list[np.ndarray]:
    """Full mip chain of a periodic (S, S, 3) tile by 2x2 box averaging, down to 1x1."""
    levels = [tile.astype(np.float32)]
    while levels[-1].shape[0] > 1:
        t = levels[-1]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return levels


def pack(tiles: list[np.ndarray]) -> TextureAtlas:
    """Mip-map and pack (TILE, TILE, 3) tiles into one TextureAtlas."""
    chunks, offsets, start = [], np.zeros((len(tiles), LEVELS), np.int64), 0
    for m, tile in enumerate(tiles):
        if tile.shape != (TILE, TILE, 3):
            raise ValueError(f"texture {m} has shape {tile.shape}, expected {(TILE, TILE, 3)}")
        for level, image in enumerate(_mips(tile)):
            offsets[m, level] = start
            chunks.append(image.ravel())
            start += image.size
    return TextureAtlas(np.concatenate(chunks).astype(np.float32), offsets)


def make_atlas(rng: np.random.Generator, palette: dict) -> TextureAtlas:
    """All materials of one sequence from its `palette` (see `scene.draw_palette`)."""
    tiles = [None] * N_MATERIALS
    tiles[ASPHALT] = _asphalt(rng, palette["asphalt"])
    tiles[SIDEWALK] = _paving(rng, palette["sidewalk"], slab=int(rng.choice([16, 32])))
    tiles[PLAZA] = _stains(rng, palette["plaza"], 0.25)
    tiles[CURB] = _paving(rng, palette["curb"], slab=64)
    tiles[WALL] = _bricks(rng, palette["wall"]) if rng.random() < 0.5 else _stains(rng, palette["wall"], 0.2)
    tiles[PAINT] = _stains(rng, (1.0, 1.0, 1.0), 0.06)
    tiles[GLASS] = _stains(rng, (0.10, 0.12, 0.15), 0.25)
    tiles[TYRE] = _stains(rng, (0.05, 0.05, 0.05), 0.3)
    tiles[POLE] = _stains(rng, palette["pole"], 0.15)
    for k in range(N_FACADES):
        tiles[FACADE0 + k] = _facade(rng, palette["facades"][k], palette["glass"])
    tiles[FOLIAGE] = _foliage(rng, random_colour(rng, rng.uniform(0.18, 0.3), (0.3, 0.6), (0.25, 0.45)))
    tiles[BARK] = _stains(rng, random_colour(rng, 0.08, (0.2, 0.45), (0.2, 0.35)), 0.3)
    return pack(tiles)
