"""Brox et al. (2004) variational optical flow, as OpenCV's CUDA ``BroxOpticalFlow`` computes it.

OpenCV's CPU wheels lack the CUDA class, so this is a batched PyTorch re-implementation of its model
and solver (NCV ``NCVBroxOpticalFlow.cu``), which differ from the paper's text:

- grey 0..1 input, optional pre-smoothing (none in OpenCV); a pyramid made by box-filter
  (area) downsampling of the previous level, sides ``ceil(size * scale**k)``, until a side is
  <= ``min_size``; one warp per level (``warps``): I1 and its derivatives are sampled bilinearly
  at (x + u, y + v) with mirrored borders;
- derivatives with the 5-tap kernel [1, -8, 0, 8, -1] / 12 of the unwarped images;
- one robust function sqrt(s^2 + eps) over brightness plus gamma times gradient constancy,
  linearised in the increment (du, dv) and lagged for ``inner_iterations`` fixed-point steps;
  smoothness weights on neighbour links, zero-flux borders; red-black SOR (``omega``);
- flow starts at zero on the coarsest level; going finer it is resized bicubically and
  multiplied by 1 / scale.

Three optional departures, off in OpenCV's preset and on in the pipeline's (chosen by measurement,
see PIPELINE_PRESET): a median filter of the flow after each level (``median_size``), no data term
where the warped position leaves the image (``mask_outside``), and more warps per level.

Two implementations compute the same flow: torch ops over the batch (red-black SOR as two masked
updates per sweep; used on CUDA) and CPU kernels (numba: the level's warp, system and SOR fused in
one call on a checkerboard-packed layout; OpenCV's median) running a whole pair per thread.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numba
import numpy as np
import torch
import torch.nn.functional as F

from pipeline.io import map_per_core

BACKENDS = ("auto", "torch", "numba")


@dataclass(frozen=True)
class BroxParams:
    """Model and solver settings; the defaults are OpenCV's (``cv::cuda::BroxOpticalFlow``)."""

    alpha: float = 0.197  # smoothness weight
    gamma: float = 50.0  # gradient-constancy weight
    scale_factor: float = 0.8  # pyramid side ratio between levels
    inner_iterations: int = 5  # lagged-nonlinearity fixed-point steps per level
    solver_iterations: int = 10  # red-black SOR sweeps per inner step
    omega: float = 1.99  # SOR relaxation
    eps: float = 1e-6  # robust function sqrt(s^2 + eps)
    min_size: int = 15  # add levels while both sides of the last one are > min_size
    max_levels: int = 150  # OpenCV's outer_iterations: a cap on the number of levels
    derivative_kernel: tuple[float, ...] = (1 / 12, -8 / 12, 0.0, 8 / 12, -1 / 12)
    presmooth_sigma: float = 0.0  # Gaussian pre-smoothing of the inputs (OpenCV: none)
    warps: int = 1  # warps (re-linearisations) per level (OpenCV: 1)
    mask_outside: bool = False  # no data term where (x + u, y + v) leaves the image (OpenCV: False)
    median_size: int = 0  # median filter of the flow after each level, odd side (OpenCV: 0, none)

    def __post_init__(self) -> None:
        if not (self.alpha > 0 and self.gamma >= 0 and 0 < self.scale_factor < 1):
            raise ValueError(f"BroxParams: need alpha > 0, gamma >= 0, 0 < scale_factor < 1: {self}")
        if min(self.inner_iterations, self.solver_iterations, self.max_levels) < 1:
            raise ValueError(f"BroxParams: iteration counts and max_levels must be >= 1: {self}")
        if self.median_size not in (0, 1, 3, 5):
            raise ValueError(f"BroxParams: median_size must be 0 (none), 3 or 5, got {self.median_size}")
        if len(self.derivative_kernel) % 2 != 1:
            raise ValueError("BroxParams: derivative_kernel must have odd length")


OPENCV_PRESET = BroxParams()
"""OpenCV's values: the reference the paper's numbers were made with."""

PIPELINE_PRESET = BroxParams(alpha=0.025, scale_factor=0.9, inner_iterations=3, solver_iterations=6, omega=1.9,
                             presmooth_sigma=0.7, min_size=8, mask_outside=True, median_size=5)
"""The pipeline's defaults, chosen by measurement (`benchmarks/bench_flow.py`) on pairs of the synthetic
world's training sequences 00-07 at 300x94 (24 pairs per step), checked on its test sequences 08-10
and on the real motorcycle stereo pair. End-point error at steps 1 / 2 / 3:

    training sequences: 0.74 / 2.71 / 3.81 px   (DIS medium 0.89 / 2.82 / 4.15; OpenCV's preset 1.38 / 4.31 / 5.65)
    test sequences:     0.53 / 1.30 / 2.07 px   (DIS medium 0.70 / 1.51 / 2.93; OpenCV's preset 0.92 / 2.40 / 4.23)
    motorcycle pair:    1.05 px                 (DIS medium 1.59; OpenCV's preset 7.31)

Three departures from OpenCV's model, each a field that OpenCV's preset leaves off: a 5x5 median of
the flow after every level (Sun, Roth & Black 2010: the largest gain, and what lets alpha drop to
0.025), no data term where the warped position leaves the image, and a pyramid down to 8 px
(coarse enough for the 60-90 px flows of near facades at step 3). A finer pyramid (0.9: 25 levels
at 300x94) with fewer steps per level (3 x 6) keeps it near 22 ms a pair on 2 cores. omega 1.9
instead of 1.99: with 1.99 the result is chaotic in float rounding (1e-6 noise on the input moved
the flow by 0.36 px on average), so CPU and GPU runs would differ."""

PRESETS = {"pipeline": PIPELINE_PRESET, "opencv": OPENCV_PRESET}


def brox_params(preset: str | BroxParams = "pipeline", **overrides) -> BroxParams:
    """A preset (name in PRESETS, or a BroxParams) with some fields replaced: ``brox_params("opencv", alpha=0.3)``."""
    base = PRESETS.get(preset) if isinstance(preset, str) else preset
    if not isinstance(base, BroxParams):
        raise ValueError(f"unknown Brox preset {preset!r}; choose one of {', '.join(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(BroxParams)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown Brox parameters {unknown}; known: {sorted(fields)}")
    if "derivative_kernel" in overrides:
        overrides["derivative_kernel"] = tuple(float(x) for x in overrides["derivative_kernel"])
    return dataclasses.replace(base, **overrides)


def pyramid_sizes(height: int, width: int, params: BroxParams) -> list[tuple[int, int]]:
    """(h, w) of each level, finest first, exactly as OpenCV sizes them (300x94: 10 levels)."""
    sizes = [(height, width)]
    factor = np.float32(params.scale_factor)  # float32 like OpenCV: 300 * 0.8**2 -> 192, not 193
    scale = factor
    while min(sizes[-1]) > params.min_size and len(sizes) < params.max_levels:
        sizes.append((math.ceil(np.float32(height) * scale), math.ceil(np.float32(width) * scale)))
        scale = np.float32(scale * factor)
    return sizes


def _area_matrix(n_out: int, n_in: int, factor: float) -> np.ndarray:
    """(n_out, n_in) box-filter weights: output k averages the input span [k, k+1) / factor."""
    edges = np.arange(n_out + 1) / factor
    lo, hi = np.minimum(edges[:-1, None], n_in - 1), edges[1:, None]  # a span past the end: last pixel
    cells = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, cells + 1) - np.maximum(lo, cells), 0.0, None)
    return (overlap / overlap.sum(axis=1, keepdims=True)).astype(np.float32)


def _downsample(images: torch.Tensor, size: tuple[int, int], factor: float) -> torch.Tensor:
    """Box-filter (area) resize (B, H, W) -> (B, h, w) with the side ratio ``factor``."""
    rows = torch.from_numpy(_area_matrix(size[0], images.shape[1], factor)).to(images.device)
    cols = torch.from_numpy(_area_matrix(size[1], images.shape[2], factor)).to(images.device)
    return rows @ images @ cols.T


def _symmetric_pad(x: torch.Tensor, pad: int, dim: int) -> torch.Tensor:
    """Pad (edge pixel repeated: "cba|abc|cba") along ``dim`` by ``pad``."""
    n = x.shape[dim]
    index = torch.arange(-pad, n + pad, device=x.device)
    index = torch.where(index < 0, -index - 1, index)
    index = torch.where(index >= n, 2 * n - 1 - index, index).clamp(0, n - 1)
    return x.index_select(dim, index)


def _filter(x: torch.Tensor, kernel: torch.Tensor, dim: int) -> torch.Tensor:
    """Correlate (B, H, W) with a 1-D odd kernel along ``dim`` (2 = x, 1 = y), mirrored borders."""
    padded = _symmetric_pad(x, kernel.numel() // 2, dim).unsqueeze(1)
    weight = kernel.view(1, 1, 1, -1) if dim == 2 else kernel.view(1, 1, -1, 1)
    return F.conv2d(padded, weight).squeeze(1)


def _gaussian_taps(sigma: float) -> np.ndarray:
    """Normalised Gaussian taps of radius ceil(3 sigma) (float32); [1] (no smoothing) for sigma 0."""
    if sigma <= 0:
        return np.ones(1, np.float32)
    radius = max(1, math.ceil(3 * sigma))
    taps = np.arange(-radius, radius + 1, dtype=np.float32)
    kernel = np.exp(-0.5 * (taps / np.float32(sigma)) ** 2)
    return (kernel / kernel.sum()).astype(np.float32)


def _presmooth(images: torch.Tensor, sigma: float) -> torch.Tensor:
    kernel = torch.from_numpy(_gaussian_taps(sigma)).to(images.device, images.dtype)
    return _filter(_filter(images, kernel, 2), kernel, 1)


def _median(x: torch.Tensor, size: int) -> torch.Tensor:
    """size x size median of (B, H, W), replicated borders as cv2.medianBlur (Sun, Roth & Black's
    flow denoising)."""
    r = size // 2
    padded = F.pad(x.unsqueeze(1), (r, r, r, r), mode="replicate").squeeze(1)
    return padded.unfold(1, size, 1).unfold(2, size, 1).reshape(*x.shape, -1).median(dim=-1).values


def _warp(stack: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Sample (B, C, H, W) bilinearly at (x + u, y + v), mirrored borders (a CUDA mirror texture)."""
    _, _, h, w = stack.shape
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=u.dtype, device=u.device),
        torch.arange(w, dtype=u.dtype, device=u.device),
        indexing="ij",
    )
    grid = torch.stack(((2 * (xs + u) + 1) / w - 1, (2 * (ys + v) + 1) / h - 1), dim=-1)
    return F.grid_sample(stack, grid, mode="bilinear", padding_mode="reflection", align_corners=False)


def _level_terms(i0: torch.Tensor, i1: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                 kernel: torch.Tensor, mask_outside: bool) -> tuple[torch.Tensor, ...]:
    """Warped data-term images of one level, each (B, H, W): Iz, Ix, Iy, Ixx, Ixy, Iyy, Ixz, Iyz;
    all zero (no data term) where (x + u, y + v) is outside the image, with ``mask_outside``."""
    ix0, iy0 = _filter(i0, kernel, 2), _filter(i0, kernel, 1)
    ix, iy = _filter(i1, kernel, 2), _filter(i1, kernel, 1)
    stack = torch.stack((i1, ix, iy, _filter(ix, kernel, 2), _filter(iy, kernel, 2), _filter(iy, kernel, 1)), 1)
    w1, wx, wy, wxx, wxy, wyy = _warp(stack, u, v).unbind(1)
    terms = (w1 - i0, wx, wy, wxx, wxy, wyy, wx - ix0, wy - iy0)
    if mask_outside:
        h, w = u.shape[-2:]
        x = torch.arange(w, dtype=u.dtype, device=u.device) + u
        y = torch.arange(h, dtype=u.dtype, device=u.device).view(-1, 1) + v
        inside = ((x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)).to(u.dtype)
        terms = tuple(t * inside for t in terms)
    return terms


# --- pure-torch solver -------------------------------------------------------------------------


def _shifts(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Edge-clamped neighbours of (B, H, W): values at (j, i-1), (j, i+1), (j-1, i), (j+1, i)."""
    p = F.pad(x.unsqueeze(1), (1, 1, 1, 1), mode="replicate").squeeze(1)
    return p[:, 1:-1, :-2], p[:, 1:-1, 2:], p[:, :-2, 1:-1], p[:, 2:, 1:-1]


def _linear_system(terms, u, v, du, dv, p: BroxParams):
    """Coefficients of the linearised Euler-Lagrange equations for (du, dv) at fixed weights.

    Returns (wl, wr, wu, wd, inv_u, inv_v, nd, bu, bv): the four link weights of each pixel, the
    inverse diagonals, the du-dv coupling and the right-hand sides (neighbour terms of u, v folded in).
    """
    iz, ix, iy, ixx, ixy, iyy, ixz, iyz = terms
    q0 = iz + ix * du + iy * dv
    q1 = ixz + ixx * du + ixy * dv
    q2 = iyz + ixy * du + iyy * dv
    data = 0.5 / (p.alpha * torch.sqrt(q0 * q0 + p.gamma * (q1 * q1 + q2 * q2) + p.eps))
    nd = data * (ix * iy + p.gamma * ixy * (ixx + iyy))
    nu = data * (ix * iz + p.gamma * (ixx * ixz + ixy * iyz))
    nv = data * (iy * iz + p.gamma * (iyy * iyz + ixy * ixz))
    den_u = data * (ix * ix + p.gamma * (ixy * ixy + ixx * ixx))
    den_v = data * (iy * iy + p.gamma * (ixy * ixy + iyy * iyy))

    # link (i-1, j)-(i, j) in wl, (i, j-1)-(i, j) in wu; central differences across a link are
    # averaged over its two ends; borders are mirrored (= replicated by one pixel)
    pu = F.pad(torch.stack((u + du, v + dv), 1), (1, 1, 1, 1), mode="replicate")
    c, left, right = pu[..., 1:-1, 1:-1], pu[..., 1:-1, :-2], pu[..., 1:-1, 2:]
    up, down, up_left, down_left, up_right = pu[..., :-2, 1:-1], pu[..., 2:, 1:-1], pu[..., :-2, :-2], pu[..., 2:, :-2], pu[..., :-2, 2:]
    along_x = c - left
    across_x = 0.25 * (down + down_left - up - up_left)
    wl = 0.5 / torch.sqrt((along_x ** 2 + across_x ** 2).sum(1) + p.eps)
    along_y = c - up
    across_y = 0.25 * (right + up_right - left - up_left)
    wu = 0.5 / torch.sqrt((along_y ** 2 + across_y ** 2).sum(1) + p.eps)
    wl[..., :, 0] = 0.0
    wu[..., 0, :] = 0.0
    wr = F.pad(wl[..., :, 1:], (0, 1))
    wd = F.pad(wu[..., 1:, :], (0, 0, 0, 1))

    total = wl + wr + wu + wd
    inv_u = 1.0 / (den_u + total)
    inv_v = 1.0 / (den_v + total)
    bu = _neighbours(u, wl, wr, wu, wd) - total * u - nu
    bv = _neighbours(v, wl, wr, wu, wd) - total * v - nv
    return wl, wr, wu, wd, inv_u, inv_v, nd, bu, bv


def _neighbours(x, wl, wr, wu, wd):
    """Weighted sum of the four neighbours of each pixel."""
    left, right, up, down = _shifts(x)
    return wl * left + wr * right + wu * up + wd * down


def _level_torch(i0, i1, u, v, kernel, p: BroxParams):
    """Increment (du, dv) of one level: lagged nonlinearity around red-black SOR, vectorised."""
    terms = _level_terms(i0, i1, u, v, kernel, p.mask_outside)
    h, w = u.shape[-2:]
    ys, xs = torch.meshgrid(torch.arange(h, device=u.device), torch.arange(w, device=u.device), indexing="ij")
    colours = [(ys + xs) % 2 == c for c in (0, 1)]
    du, dv = torch.zeros_like(u), torch.zeros_like(v)
    for _ in range(p.inner_iterations):
        wl, wr, wu, wd, inv_u, inv_v, nd, bu, bv = _linear_system(terms, u, v, du, dv, p)
        for _ in range(p.solver_iterations):
            for mask in colours:
                new_du = (1 - p.omega) * du + p.omega * inv_u * (_neighbours(du, wl, wr, wu, wd) + bu - nd * dv)
                du = torch.where(mask, new_du, du)
                new_dv = (1 - p.omega) * dv + p.omega * inv_v * (_neighbours(dv, wl, wr, wu, wd) + bv - nd * du)
                dv = torch.where(mask, new_dv, dv)
    return du, dv


# --- numba level kernel (fast CPU path) --------------------------------------------------------
# The same steps as the torch path, fused per pair. The SOR runs on a checkerboard-packed layout:
# colour c = (i + j) % 2 of pixel (j, i) lives at [c, j + 1, i // 2 + 1] of zero-padded arrays, so
# each half-sweep is a contiguous, branch-free loop that LLVM vectorises.

_jit = numba.njit(cache=True, fastmath=True, error_model="numpy", nogil=True)


@_jit
def _mirror(n, size):  # pragma: no cover - compiled
    """Index n folded into 0..size-1 with the edge pixel repeated ("cba|abc|cba")."""
    n = -n - 1 if n < 0 else n
    n = 2 * size - 1 - n if n >= size else n
    return min(max(n, 0), size - 1)


@_jit
def _pad(img, r):  # pragma: no cover - compiled
    h, w = img.shape
    out = np.empty((h + 2 * r, w + 2 * r), np.float32)
    for j in range(h + 2 * r):
        sj = _mirror(j - r, h)
        for i in range(w + 2 * r):
            out[j, i] = img[sj, _mirror(i - r, w)]
    return out


@_jit
def _correlate(img, kernel, along_x):  # pragma: no cover - compiled
    """1-D correlation of (H, W) with an odd kernel along x or y, mirrored borders."""
    h, w = img.shape
    r = kernel.size // 2
    padded = _pad(img, r)
    out = np.zeros((h, w), np.float32)
    for t in range(kernel.size):
        c = kernel[t]
        for j in range(h):
            jj = j + r if along_x else j + t
            ii = t if along_x else r
            for i in range(w):
                out[j, i] += c * padded[jj, i + ii]
    return out


@_jit
def _reflect_coordinate(x, size):  # pragma: no cover - compiled
    """grid_sample's "reflection" padding (align_corners=False): fold about -0.5 and size - 0.5, clip."""
    if 0 <= x <= size - 1:
        return x
    m = abs(x + np.float32(0.5))
    flips = np.floor(m / size)
    extra = m - flips * size
    x = (extra if flips % 2 == 0 else size - extra) - np.float32(0.5)
    return min(max(x, np.float32(0.0)), np.float32(size - 1))


@_jit
def _pack(natural, packed):  # pragma: no cover - compiled
    """Scatter (H, W) into the checkerboard-packed layout (2, H + 2, ceil(W / 2) + 2)."""
    h, w = natural.shape
    for c in range(2):
        for j in range(h):
            p = (j + c) % 2
            for k in range((w - p + 1) // 2):
                packed[c, j + 1, k + 1] = natural[j, 2 * k + p]


@_jit
def _unpack(packed, natural):  # pragma: no cover - compiled
    h, w = natural.shape
    for c in range(2):
        for j in range(h):
            p = (j + c) % 2
            for k in range((w - p + 1) // 2):
                natural[j, 2 * k + p] = packed[c, j + 1, k + 1]


@_jit
def _replicate_pad(img):  # pragma: no cover - compiled
    h, w = img.shape
    out = np.empty((h + 2, w + 2), np.float32)
    out[1:-1, 1:-1] = img
    out[0, 1:-1], out[-1, 1:-1] = img[0], img[-1]
    out[:, 0], out[:, -1] = out[:, 1], out[:, -2]
    return out


@_jit
def _warp_terms(i0, i1, u, v, kernel, mask_outside):  # pragma: no cover - compiled
    """(8, H, W): Iz, Ix, Iy, Ixx, Ixy, Iyy, Ixz, Iyz with I1's images sampled at (x + u, y + v);
    zero where that is outside the image, with ``mask_outside``."""
    h, w = u.shape
    one = np.float32(1.0)
    ix0, iy0 = _correlate(i0, kernel, True), _correlate(i0, kernel, False)
    ix1, iy1 = _correlate(i1, kernel, True), _correlate(i1, kernel, False)
    ixx1, ixy1, iyy1 = _correlate(ix1, kernel, True), _correlate(iy1, kernel, True), _correlate(iy1, kernel, False)
    out = np.empty((8, h, w), np.float32)
    for j in range(h):
        for i in range(w):
            x0, y0 = np.float32(i) + u[j, i], np.float32(j) + v[j, i]
            if mask_outside and not (0 <= x0 <= w - 1 and 0 <= y0 <= h - 1):
                for t in range(8):
                    out[t, j, i] = 0.0
                continue
            x, y = _reflect_coordinate(x0, w), _reflect_coordinate(y0, h)
            xa, ya = int(x), int(y)
            xb, yb = min(xa + 1, w - 1), min(ya + 1, h - 1)
            fx, fy = x - np.float32(xa), y - np.float32(ya)
            w00, w01 = (one - fy) * (one - fx), (one - fy) * fx
            w10, w11 = fy * (one - fx), fy * fx
            out[0, j, i] = w00 * i1[ya, xa] + w01 * i1[ya, xb] + w10 * i1[yb, xa] + w11 * i1[yb, xb] - i0[j, i]
            out[1, j, i] = w00 * ix1[ya, xa] + w01 * ix1[ya, xb] + w10 * ix1[yb, xa] + w11 * ix1[yb, xb]
            out[2, j, i] = w00 * iy1[ya, xa] + w01 * iy1[ya, xb] + w10 * iy1[yb, xa] + w11 * iy1[yb, xb]
            out[3, j, i] = w00 * ixx1[ya, xa] + w01 * ixx1[ya, xb] + w10 * ixx1[yb, xa] + w11 * ixx1[yb, xb]
            out[4, j, i] = w00 * ixy1[ya, xa] + w01 * ixy1[ya, xb] + w10 * ixy1[yb, xa] + w11 * ixy1[yb, xb]
            out[5, j, i] = w00 * iyy1[ya, xa] + w01 * iyy1[ya, xb] + w10 * iyy1[yb, xa] + w11 * iyy1[yb, xb]
            out[6, j, i] = out[1, j, i] - ix0[j, i]
            out[7, j, i] = out[2, j, i] - iy0[j, i]
    return out


@_jit
def _level_one(i0, i1, u, v, kernel, alpha, gamma, eps, omega, n_inner, n_solver, mask_outside, du,
               dv):  # pragma: no cover
    """Increment (du, dv) (written in place, (H, W)) of one level for one pair."""
    h, w = u.shape
    f32 = np.float32
    alpha, gamma, eps, omega = f32(alpha), f32(gamma), f32(eps), f32(omega)
    half, quarter, one = f32(0.5), f32(0.25), f32(1.0)
    iz, ix, iy, ixx, ixy, iyy, ixz, iyz = _warp_terms(i0, i1, u, v, kernel, mask_outside)
    up, vp = _replicate_pad(u), _replicate_pad(v)
    fu, fv = up.copy(), vp.copy()
    sx, sy = np.zeros((h, w + 1), np.float32), np.zeros((h + 1, w), np.float32)
    nd, inv_u, inv_v = np.empty((h, w), np.float32), np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    bu, bv = np.empty((h, w), np.float32), np.empty((h, w), np.float32)
    shape = (2, h + 2, (w + 1) // 2 + 2)
    pdu, pdv, pnd = np.zeros(shape, np.float32), np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    pinv_u, pinv_v = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    pbu, pbv = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
    pwl, pwr, pwu, pwd = (np.zeros(shape, np.float32), np.zeros(shape, np.float32),
                          np.zeros(shape, np.float32), np.zeros(shape, np.float32))
    du[:], dv[:] = 0.0, 0.0
    for _ in range(n_inner):
        if _ > 0:
            fu, fv = _replicate_pad(u + du), _replicate_pad(v + dv)
        # smoothness weights of the links (j, i-1)-(j, i) in sx[j, i] and (j-1, i)-(j, i) in sy[j, i]
        for j in range(h):
            for i in range(1, w):
                ux = fu[j + 1, i + 1] - fu[j + 1, i]
                vx = fv[j + 1, i + 1] - fv[j + 1, i]
                uy = quarter * (fu[j + 2, i + 1] + fu[j + 2, i] - fu[j, i + 1] - fu[j, i])
                vy = quarter * (fv[j + 2, i + 1] + fv[j + 2, i] - fv[j, i + 1] - fv[j, i])
                sx[j, i] = half / np.sqrt(ux * ux + vx * vx + uy * uy + vy * vy + eps)
        for j in range(1, h):
            for i in range(w):
                uy = fu[j + 1, i + 1] - fu[j, i + 1]
                vy = fv[j + 1, i + 1] - fv[j, i + 1]
                ux = quarter * (fu[j + 1, i + 2] + fu[j, i + 2] - fu[j + 1, i] - fu[j, i])
                vx = quarter * (fv[j + 1, i + 2] + fv[j, i + 2] - fv[j + 1, i] - fv[j, i])
                sy[j, i] = half / np.sqrt(ux * ux + vx * vx + uy * uy + vy * vy + eps)
        # data term (lagged in du, dv), diagonals, coupling and right-hand sides
        for j in range(h):
            for i in range(w):
                a, b = du[j, i], dv[j, i]
                gx, gy, gxx, gxy, gyy = ix[j, i], iy[j, i], ixx[j, i], ixy[j, i], iyy[j, i]
                gz, gxz, gyz = iz[j, i], ixz[j, i], iyz[j, i]
                q0 = gz + gx * a + gy * b
                q1 = gxz + gxx * a + gxy * b
                q2 = gyz + gxy * a + gyy * b
                d = half / (alpha * np.sqrt(q0 * q0 + gamma * (q1 * q1 + q2 * q2) + eps))
                sl, sr, su, sd = sx[j, i], sx[j, i + 1], sy[j, i], sy[j + 1, i]
                total = sl + sr + su + sd
                nd[j, i] = d * (gx * gy + gamma * gxy * (gxx + gyy))
                inv_u[j, i] = one / (d * (gx * gx + gamma * (gxy * gxy + gxx * gxx)) + total)
                inv_v[j, i] = one / (d * (gy * gy + gamma * (gxy * gxy + gyy * gyy)) + total)
                bu[j, i] = (sl * up[j + 1, i] + sr * up[j + 1, i + 2] + su * up[j, i + 1] + sd * up[j + 2, i + 1]
                            - total * up[j + 1, i + 1] - d * (gx * gz + gamma * (gxx * gxz + gxy * gyz)))
                bv[j, i] = (sl * vp[j + 1, i] + sr * vp[j + 1, i + 2] + su * vp[j, i + 1] + sd * vp[j + 2, i + 1]
                            - total * vp[j + 1, i + 1] - d * (gy * gz + gamma * (gyy * gyz + gxy * gxz)))
        for natural, packed in ((nd, pnd), (inv_u, pinv_u), (inv_v, pinv_v), (bu, pbu), (bv, pbv),
                                (du, pdu), (dv, pdv)):
            _pack(natural, packed)
        _pack(sx[:, :w], pwl)
        _pack(sx[:, 1:], pwr)
        _pack(sy[:h], pwu)
        _pack(sy[1:], pwd)
        # red-black SOR: colour c's left/right neighbours sit at packed columns k - 1 + p and k + p
        for _ in range(n_solver):
            for c in range(2):
                o = 1 - c
                for r in range(1, h + 1):
                    p = (r - 1 + c) % 2
                    for k in range(1, (w - p + 1) // 2 + 1):
                        a = (one - omega) * pdu[c, r, k] + omega * pinv_u[c, r, k] * (
                            pwl[c, r, k] * pdu[o, r, k - 1 + p] + pwr[c, r, k] * pdu[o, r, k + p]
                            + pwu[c, r, k] * pdu[o, r - 1, k] + pwd[c, r, k] * pdu[o, r + 1, k]
                            + pbu[c, r, k] - pnd[c, r, k] * pdv[c, r, k])
                        pdu[c, r, k] = a
                        pdv[c, r, k] = (one - omega) * pdv[c, r, k] + omega * pinv_v[c, r, k] * (
                            pwl[c, r, k] * pdv[o, r, k - 1 + p] + pwr[c, r, k] * pdv[o, r, k + p]
                            + pwu[c, r, k] * pdv[o, r - 1, k] + pwd[c, r, k] * pdv[o, r + 1, k]
                            + pbv[c, r, k] - pnd[c, r, k] * a)
        _unpack(pdu, du)
        _unpack(pdv, dv)


@_jit
def _downsample_nb(img, rows, cols):  # pragma: no cover - compiled
    """Box-filter resize (H, W) -> (h, w): rows @ img @ cols.T with the (h, H) and (w, W) area
    matrices of `_area_matrix` (their few non-zero weights per output)."""
    h, w = rows.shape[0], cols.shape[0]
    tmp = np.zeros((h, img.shape[1]), np.float32)
    for j in range(h):
        for a in range(img.shape[0]):
            r = rows[j, a]
            if r != 0.0:
                for i in range(img.shape[1]):
                    tmp[j, i] += r * img[a, i]
    out = np.zeros((h, w), np.float32)
    for i in range(w):
        for b in range(img.shape[1]):
            c = cols[i, b]
            if c != 0.0:
                for j in range(h):
                    out[j, i] += c * tmp[j, b]
    return out


@_jit
def _cubic_taps(k, scale, n):  # pragma: no cover - compiled
    """Output sample k of a bicubic resize with source step `scale` over n inputs: PyTorch's weights
    (A = -0.75, align_corners=False) of the taps at offsets -1..2 and their edge-clamped indices."""
    src = scale * (k + np.float32(0.5)) - np.float32(0.5)
    base = int(np.floor(src))
    t = src - base
    a = np.float32(-0.75)
    x = t + np.float32(1.0)
    w0 = ((a * x - 5 * a) * x + 8 * a) * x - 4 * a
    w1 = ((a + 2) * t - (a + 3)) * t * t + 1
    x = np.float32(1.0) - t
    w2 = ((a + 2) * x - (a + 3)) * x * x + 1
    x = x + np.float32(1.0)
    w3 = ((a * x - 5 * a) * x + 8 * a) * x - 4 * a
    i0, i1 = min(max(base - 1, 0), n - 1), min(max(base, 0), n - 1)
    i2, i3 = min(max(base + 1, 0), n - 1), min(max(base + 2, 0), n - 1)
    return w0, w1, w2, w3, i0, i1, i2, i3


@_jit
def _bicubic_nb(img, h, w, gain):  # pragma: no cover - compiled
    """F.interpolate(mode="bicubic", align_corners=False) of (H, W) to (h, w), times `gain`."""
    hin, win = img.shape
    tmp = np.empty((hin, w), np.float32)
    for i in range(w):  # along x
        w0, w1, w2, w3, c0, c1, c2, c3 = _cubic_taps(i, np.float32(win / w), win)
        for j in range(hin):
            tmp[j, i] = w0 * img[j, c0] + w1 * img[j, c1] + w2 * img[j, c2] + w3 * img[j, c3]
    out = np.empty((h, w), np.float32)
    for j in range(h):  # along y
        w0, w1, w2, w3, r0, r1, r2, r3 = _cubic_taps(j, np.float32(hin / h), hin)
        for i in range(w):
            out[j, i] = gain * (w0 * tmp[r0, i] + w1 * tmp[r1, i] + w2 * tmp[r2, i] + w3 * tmp[r3, i])
    return out


def _flow_one(i0: np.ndarray, i1: np.ndarray, sizes: Sequence[tuple[int, int]], p: BroxParams,
              kernel: np.ndarray, smoothing: np.ndarray,
              area_matrices: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The coarse-to-fine estimate of one (H, W) pair in CPU kernels, as `_pyramid_flow` does it in
    torch ops: (2, H, W) flow. area_matrices: (rows, cols) making each coarser level from the one
    before. The median filter is OpenCV's (SIMD, GIL released)."""
    import cv2

    if smoothing.size > 1:
        i0, i1 = (_correlate(_correlate(x, smoothing, True), smoothing, False) for x in (i0, i1))
    pyramid = [(i0, i1)]
    for rows, cols in area_matrices:
        pyramid.append(tuple(_downsample_nb(x, rows, cols) for x in pyramid[-1]))
    u = np.zeros(sizes[-1], np.float32)
    v = np.zeros_like(u)
    for level in range(len(sizes) - 1, -1, -1):
        du, dv = np.empty_like(u), np.empty_like(v)
        for _ in range(p.warps):
            _level_one(*pyramid[level], u, v, kernel, p.alpha, p.gamma, p.eps, p.omega, p.inner_iterations,
                       p.solver_iterations, p.mask_outside, du, dv)
            u, v = u + du, v + dv
        if p.median_size > 1:
            u, v = cv2.medianBlur(u, p.median_size), cv2.medianBlur(v, p.median_size)
        if level:
            gain = np.float32(1 / p.scale_factor)
            u, v = (_bicubic_nb(x, *sizes[level - 1], gain) for x in (u, v))
    return np.stack((u, v))


def _flow_numba(first: torch.Tensor, second: torch.Tensor, p: BroxParams) -> torch.Tensor:
    """(B, H, W) CPU grey pairs -> (B, 2, H, W) flow, one `_flow_one` call per pair on a thread pool
    (the kernel releases the GIL). Python threads rather than numba's parallel loop: its OpenMP
    layer spins idle threads, which doubles the CPU time on a shared machine."""
    i0, i1 = (t.float().contiguous().numpy() for t in (first, second))
    sizes = pyramid_sizes(i0.shape[1], i0.shape[2], p)
    kernel = np.array(p.derivative_kernel, np.float32)
    smoothing = _gaussian_taps(p.presmooth_sigma)
    area = [(_area_matrix(h, finer[0], p.scale_factor), _area_matrix(w, finer[1], p.scale_factor))
            for finer, (h, w) in zip(sizes, sizes[1:])]
    flow = np.empty((len(i0), 2, *i0.shape[1:]), np.float32)

    def one(b: int) -> None:
        flow[b] = _flow_one(i0[b], i1[b], sizes, p, kernel, smoothing, area)

    map_per_core(one, range(len(i0)))
    return torch.from_numpy(flow)


# --- driver ------------------------------------------------------------------------------------


@contextlib.contextmanager
def _single_torch_thread(device: torch.device) -> Iterator[None]:
    """Run CPU torch ops on one thread: they are many and tiny, and torch's fork-join per op made the
    torch path 40x slower on a shared 2-core machine (12 s instead of 0.3 s for a 48x96 pair). Only
    the torch backend on a CPU runs here; the CPU default (numba) runs pairs on threads of its own."""
    if device.type != "cpu":
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def brox_flow(first: torch.Tensor, second: torch.Tensor, params: BroxParams = PIPELINE_PRESET,
              backend: str = "auto") -> torch.Tensor:
    """Dense flow from ``first`` to ``second``.

    first, second: (B, H, W) float grey images in 0..1 on any device.
    Returns (B, 2, H, W) float32 flow in pixels (u then v) on the inputs' device.
    backend: "torch" (vectorised red-black SOR), "numba" (fused CPU kernel, CPU tensors only) or
    "auto" (numba on CPU, torch elsewhere).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown Brox backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if first.shape != second.shape or first.dim() != 3:
        raise ValueError(f"brox_flow needs two (B, H, W) batches of one shape, got {tuple(first.shape)} "
                         f"and {tuple(second.shape)}")
    if backend == "auto":
        backend = "numba" if first.device.type == "cpu" else "torch"
    if backend == "numba" and first.device.type != "cpu":
        raise ValueError("the numba Brox backend runs on CPU tensors only")
    with torch.no_grad():
        if backend == "numba":
            return _flow_numba(first, second, params)
        with _single_torch_thread(first.device):
            return _pyramid_flow(first, second, params)


def _pyramid_flow(first, second, params: BroxParams) -> torch.Tensor:
    """The coarse-to-fine estimate in torch ops (`_flow_one` is the same in one CPU kernel)."""
    i0, i1 = first.float(), second.float()
    if params.presmooth_sigma > 0:
        i0, i1 = _presmooth(i0, params.presmooth_sigma), _presmooth(i1, params.presmooth_sigma)
    sizes = pyramid_sizes(i0.shape[1], i0.shape[2], params)
    pyramid = [(i0, i1)]
    for size in sizes[1:]:
        pyramid.append(tuple(_downsample(x, size, params.scale_factor) for x in pyramid[-1]))
    kernel = torch.tensor(params.derivative_kernel, dtype=torch.float32, device=i0.device)

    u = torch.zeros_like(pyramid[-1][0])
    v = torch.zeros_like(u)
    for level in range(len(sizes) - 1, -1, -1):
        a, b = pyramid[level]
        for _ in range(params.warps):
            du, dv = _level_torch(a, b, u, v, kernel, params)
            u, v = u + du, v + dv
        if params.median_size > 1:
            u, v = _median(u, params.median_size), _median(v, params.median_size)
        if level:
            flow = F.interpolate(torch.stack((u, v), 1), size=sizes[level - 1], mode="bicubic",
                                 align_corners=False) / params.scale_factor
            u, v = flow[:, 0].contiguous(), flow[:, 1].contiguous()
    return torch.stack((u, v), 1)


def make_flow(method: str, device, params: dict):
    """The registry's factory (`pipeline.flow.METHODS`): BF of uint8 batches on `device` (default CUDA when
    present), with ``preset`` and ``backend`` taken from params and the rest as BroxParams overrides."""
    from pipeline.imaging import to_grey

    params = dict(params)
    settings = brox_params(params.pop("preset", "pipeline"), **{k: v for k, v in params.items() if k != "backend"})
    backend = params.get("backend", "auto")
    dev = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")

    def run(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        grey = [torch.from_numpy(to_grey(x)).to(dev, torch.float32) / 255.0 for x in (a, b)]
        return brox_flow(*grey, settings, backend=backend).cpu().numpy()

    return run
