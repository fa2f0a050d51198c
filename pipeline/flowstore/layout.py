"""The flow store's on-disk layout: opening a store by URL, encodings, chunk presence, checksums.

Shared by the writer (`compute`) and the readers (`read`), so that both agree on every key.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import logging
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import zarr
from zarr.codecs import BloscCodec
from zarr.core.sync import sync

from pipeline.errors import InputError

log = logging.getLogger(__name__)

LAYOUT = "lsvo-flowstore/1"
POSE_FIELDS = ("tx", "ty", "tz", "a", "b", "c")


# encoding -> (stored dtype, scale: stored value * scale = pixels, fill value that real data never takes)
ENCODINGS: dict[str, tuple[np.dtype, float, float | int]] = {
    "int16": (np.dtype(np.int16), 0.01, -32768),  # fixed point, +-327.67 px; encoded values clip at +-32767
    "float16": (np.dtype(np.float16), 1.0, float("nan")),  # NaN is never stored: fields are checked finite
}
DEFAULT_ENCODING = "int16"

# Chosen on real DIS flow of KITTI at 300x94 (benchmarks/bench_store.py): int16 + lz4 + byte shuffle
# stores 3.7x less than float32 (zstd: 4-5x) for 0.35 ms of CPU per pair to encode and write (zstd:
# 0.64-2.9 ms, float16 any codec >= 0.87 ms), 6-10 % of DIS-medium's flow time, and reads
# at ~3,700 samples/s per core (float16: ~2,000).
CODEC = BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def zarr_store(url: str | os.PathLike, read_only: bool = False) -> zarr.abc.store.Store:
    """A zarr store for a local path, a ``file://`` URL or any other fsspec URL (``memory://``, ``s3://``).

    Local paths and ``file://`` URLs use zarr's LocalStore, which writes each chunk to a
    ``*.partial`` temporary and renames it (fsspec's local files would be written in place).
    """
    url = os.fspath(url)
    parsed = urlparse(url)
    if parsed.scheme == "file":
        return zarr.storage.LocalStore(parsed.path, read_only=read_only)
    if "://" in url:
        return zarr.storage.FsspecStore.from_url(url, read_only=read_only)
    return zarr.storage.LocalStore(url, read_only=read_only)


def local_root(url: str | os.PathLike) -> Path | None:
    """The folder of a local store, None for remote or in-memory stores."""
    url = os.fspath(url)
    parsed = urlparse(url)
    if parsed.scheme == "file":
        return Path(parsed.path)
    return None if "://" in url else Path(url)


def open_root(url: str | os.PathLike, mode: str = "r") -> zarr.Group:
    """The store's root group; readers use consolidated metadata, writers never do (it may be stale)."""
    store = zarr_store(url, read_only=mode == "r")
    try:
        with _quiet_consolidated():
            return zarr.open_group(store, mode=mode, zarr_format=3, use_consolidated=None if mode == "r" else False)
    except (FileNotFoundError, zarr.errors.GroupNotFoundError, zarr.errors.NodeTypeValidationError):
        raise InputError(f"{url}: not a flow store (no zarr group there)") from None


def consolidate(url: str | os.PathLike) -> None:
    """Rewrite the consolidated metadata (all groups' and arrays' metadata in the root ``zarr.json``)."""
    with _quiet_consolidated():
        zarr.consolidate_metadata(zarr_store(url))


@contextlib.contextmanager
def _quiet_consolidated() -> Iterator[None]:
    """Zarr warns that consolidated metadata is not in the v3 spec yet; we rely on it knowingly."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning)
        yield


def encode(flow: np.ndarray, encoding: str) -> np.ndarray:
    """(n, 2, H, W) float pixels -> stored values (rounded to the encoding's step, clipped to its range)."""
    dtype, scale, _ = ENCODINGS[encoding]
    limit = value_limit(encoding)
    if dtype.kind == "i":
        from pipeline.flowstore.kernels import to_fixed  # numba: only writers compile it

        out = np.empty(flow.shape, dtype)
        to_fixed(np.ascontiguousarray(flow, dtype=np.float32).ravel(), np.float32(1 / scale), np.float32(limit),
                 out.ravel())
        return out
    return np.clip(flow, -limit, limit).astype(dtype)


def value_limit(encoding: str) -> float:
    """Largest stored magnitude of an encoding (the most negative int16 is the fill value)."""
    dtype = ENCODINGS[encoding][0]
    return float(np.finfo(dtype).max if dtype.kind == "f" else np.iinfo(dtype).max)


def decode(raw: np.ndarray, encoding: str, scale: float, where: str) -> np.ndarray:
    """Stored values -> float32 pixels; a fill value means a chunk vanished from disk: InputError."""
    dtype, _, fill = ENCODINGS[encoding]
    flow = np.multiply(raw, np.float32(scale), dtype=np.float32)
    # one pass each: int16's fill is its minimum; a float16 NaN fill makes the sum NaN
    missing = raw.min() == fill if dtype.kind == "i" else not np.isfinite(flow.sum(dtype=np.float64))
    if missing:
        raise InputError(f"{where}: a flow chunk is missing on disk (reads as the fill value)")
    return flow


def chunk_keys(array: zarr.Array) -> list[str]:
    """Store keys of all chunks of `array`, in C order of the chunk grid."""
    grid = itertools.product(*(range(n) for n in array.cdata_shape))
    return [f"{array.path}/{array.metadata.encode_chunk_key(coords)}" for coords in grid]


def present_chunks(array: zarr.Array) -> np.ndarray:
    """(nchunks,) bool: which chunks exist in the store, from one listing of the array's prefix.

    Zarr reads a missing chunk as its fill value, so readers and the resume logic ask the store.
    """
    async def listing() -> set[str]:
        return {key async for key in array.store.list_prefix(f"{array.path}/")}

    found = sync(listing())
    return np.array([key in found for key in chunk_keys(array)], dtype=bool)


def clean_partials(url: str | os.PathLike) -> int:
    """Remove ``*.partial`` temporaries a killed writer left in a local store; returns how many."""
    root = local_root(url)
    if root is None or not root.is_dir():
        return 0
    leftovers = [p for p in root.rglob("*.partial") if p.is_file()]
    for path in leftovers:
        path.unlink()
    if leftovers:
        log.info("%s: removed %d *.partial leftovers of an interrupted run", url, len(leftovers))
    return len(leftovers)


def frame_store_checksum(images, poses: np.ndarray, block: int = 256) -> str:
    """sha256 of a frame store's content: the images (N, H, W, C) uint8 bytes, then the float64 poses.

    Content rather than file bytes, so that rewriting an identical store does not trigger a recompute.
    """
    digest = hashlib.sha256()
    for start in range(0, len(images), block):
        digest.update(np.ascontiguousarray(images[start:start + block]).tobytes())
    digest.update(np.ascontiguousarray(poses, dtype=np.float64).tobytes())
    return digest.hexdigest()
