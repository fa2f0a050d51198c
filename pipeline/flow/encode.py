"""Flow files: Middlebury ``.flo`` and ``.npy`` (the colour wheel is `pipeline.flowcolor`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io import atomic_path

FLO_MAGIC = np.float32(202021.25)


def read_flo(path: str | Path) -> np.ndarray:
    """Middlebury ``.flo`` -> (2, H, W) float32 (u then v)."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) < 12 or np.frombuffer(raw, "<f4", 1)[0] != FLO_MAGIC:
        raise InputError(f"{path}: not a .flo file (bad magic number)")
    width, height = (int(x) for x in np.frombuffer(raw, "<i4", 2, offset=4))
    if width <= 0 or height <= 0 or len(raw) != 12 + 8 * width * height:
        raise InputError(f"{path}: .flo header says {width}x{height} but the file has {len(raw)} bytes")
    data = np.frombuffer(raw, "<f4", 2 * width * height, offset=12).reshape(height, width, 2)
    return np.ascontiguousarray(data.transpose(2, 0, 1))


def write_flo(path: str | Path, flow: np.ndarray) -> None:
    """(2, H, W) flow -> Middlebury ``.flo`` (little-endian), written atomically."""
    flow = _check_flow(flow, path)
    header = np.array([FLO_MAGIC], "<f4").tobytes() + np.array(flow.shape[:0:-1], "<i4").tobytes()
    with atomic_path(path) as tmp:
        tmp.write_bytes(header + flow.transpose(1, 2, 0).astype("<f4").tobytes())


def read_flow(path: str | Path) -> np.ndarray:
    """Read ``.flo`` or ``.npy`` flow as (2, H, W) float32."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such flow file")
    if path.suffix == ".flo":
        return read_flo(path)
    if path.suffix == ".npy":
        return _check_flow(np.load(path, allow_pickle=False), path)
    raise InputError(f"{path}: unknown flow file type (use .flo or .npy)")


def write_flow(path: str | Path, flow: np.ndarray) -> None:
    """Write (2, H, W) flow as ``.flo`` or ``.npy`` (by suffix), atomically."""
    path = Path(path)
    if path.suffix == ".flo":
        write_flo(path, flow)
    elif path.suffix == ".npy":
        flow = _check_flow(flow, path)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.save(fh, flow)
    else:
        raise InputError(f"{path}: unknown flow file type (use .flo or .npy)")


def _check_flow(flow: np.ndarray, path: str | Path) -> np.ndarray:
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[0] != 2 or flow.shape[1] < 1 or flow.shape[2] < 1:
        raise InputError(f"{path}: flow must be (2,H,W), got {flow.shape}")
    return flow.astype(np.float32, copy=False)
