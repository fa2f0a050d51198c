"""Ground-truth depth and optical flow of the synthetic world.

Depth is stored per sequence in ``sequences/NN/gt_depth.h5``: dataset ``depth`` (N, H, W) float16,
z-depth in metres of each pixel centre, inf where the ray sees the sky; gzip-compressed with the
shuffle filter, one frame per chunk. Flow from frame i to any frame j is not stored: `gt_flow`
computes it exactly from depth_i, the two poses and K, so the d1/d2/d3 variants all share it.
`gt_flow_at_size` is the one way to get it at another resolution (e.g. 300x94 for the flow EPE).
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from pipeline.errors import InputError
from pipeline.geometry import relative_pose

DEPTH_FILE = "gt_depth.h5"
OCCLUSION_TOLERANCE = 0.03  # relative inverse-depth difference that counts as occluded


def depth_path(root: Path, sequence: str) -> Path:
    return Path(root) / "sequences" / sequence / DEPTH_FILE


def load_depth(root: Path, sequence: str, frames: list[int] | None = None) -> np.ndarray:
    """GT depth of `sequence` as float32 (N, H, W), or (len(frames), H, W) for the given frame indices; inf = sky."""
    import h5py

    path = depth_path(root, sequence)
    if not path.is_file():
        raise InputError(f"{path}: ground-truth depth not found (only the synthetic dataset has it)")
    with h5py.File(path, "r") as h5:
        if "depth" not in h5:
            raise InputError(f"{path}: no 'depth' dataset")
        data = h5["depth"]
        out = data[()] if frames is None else np.stack([data[int(k)] for k in frames])
    return out.astype(np.float32)


def gt_flow(depth_i: np.ndarray, pose_i: np.ndarray, pose_j: np.ndarray, K: np.ndarray,
            depth_j: np.ndarray | None = None,
            tolerance: float = OCCLUSION_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """Exact optical flow from frame i to frame j of a static scene, from depth and poses.

    depth_i, depth_j: (H, W) z-depth of frames i and j (inf = sky). pose_i, pose_j: camera-to-world
    (4, 4) or (3, 4). K: (3, 3) intrinsics of the depth maps' resolution (pixel centres at integers).
    Returns flow (2, H, W) float32 (u, v in pixels, 0 where invalid) and valid (H, W) bool: finite
    depth, in front of camera j, landing inside frame j, and, when depth_j is given, not occluded
    there (1 / z_projected within `tolerance` (relative) of frame j's inverse depth, bilinearly
    interpolated: exact on planes, conservative at depth edges).
    """
    depth_i = np.ascontiguousarray(depth_i, dtype=np.float64)
    h, w = depth_i.shape
    K = np.ascontiguousarray(np.asarray(K, dtype=np.float64)[:3, :3])
    motion = relative_pose(pose_j, pose_i)  # frame i's camera in frame j's
    inverse_j = np.zeros((0, 0)) if depth_j is None else 1.0 / np.asarray(depth_j, dtype=np.float64)  # sky: 0
    flow = np.empty((2, h, w), np.float32)
    valid = np.empty((h, w), np.bool_)
    _project(depth_i, inverse_j, np.linalg.inv(K), K, np.ascontiguousarray(motion[:3, :3], dtype=np.float64),
             np.ascontiguousarray(motion[:3, 3], dtype=np.float64), tolerance, flow, valid)
    return flow, valid


@numba.njit(cache=True, nogil=True)
def _project(depth_i, inverse_j, K_inv, K, R, t, tolerance, flow, valid):  # pragma: no cover - compiled
    """Per pixel of depth_i: back-project, move by (R, t), project with K; see gt_flow. An empty
    inverse_j (0, 0) skips the occlusion test."""
    h, w = depth_i.shape
    occlusion = inverse_j.shape[0] > 0
    for y in range(h):
        for x in range(w):
            flow[0, y, x], flow[1, y, x], valid[y, x] = 0.0, 0.0, False
            z = depth_i[y, x]
            if not (np.isfinite(z) and z > 0):
                continue
            ray = (K_inv[0, 0] * x + K_inv[0, 1] * y + K_inv[0, 2],
                   K_inv[1, 0] * x + K_inv[1, 1] * y + K_inv[1, 2],
                   K_inv[2, 0] * x + K_inv[2, 1] * y + K_inv[2, 2])
            moved = (R[0, 0] * ray[0] * z + R[0, 1] * ray[1] * z + R[0, 2] * ray[2] * z + t[0],
                     R[1, 0] * ray[0] * z + R[1, 1] * ray[1] * z + R[1, 2] * ray[2] * z + t[1],
                     R[2, 0] * ray[0] * z + R[2, 1] * ray[1] * z + R[2, 2] * ray[2] * z + t[2])
            zj = moved[2]
            if zj <= 1e-6:
                continue
            xn, yn = moved[0] / zj, moved[1] / zj
            uj = K[0, 0] * xn + K[0, 1] * yn + K[0, 2]
            vj = K[1, 0] * xn + K[1, 1] * yn + K[1, 2]
            if not (0.0 <= uj <= w - 1 and 0.0 <= vj <= h - 1):
                continue
            if occlusion:  # frame j's inverse depth, bilinear at (uj, vj)
                u0, v0 = min(int(uj), w - 2), min(int(vj), h - 2)
                fu, fv = uj - u0, vj - v0
                top = inverse_j[v0, u0] * (1 - fu) + inverse_j[v0, u0 + 1] * fu
                bottom = inverse_j[v0 + 1, u0] * (1 - fu) + inverse_j[v0 + 1, u0 + 1] * fu
                if 1.0 / zj < (top * (1 - fv) + bottom * fv) * (1.0 - tolerance):
                    continue
            flow[0, y, x], flow[1, y, x], valid[y, x] = uj - x, vj - y, True


def resize_flow(flow: np.ndarray, valid: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(2, H, W) flow and (H, W) valid -> (2, height, width), (height, width).

    Area-averages the flow and scales u, v by the size ratios; a target pixel is valid only where
    every source pixel that contributes to it is valid (OpenCV INTER_AREA weights).
    """
    import cv2

    h, w = valid.shape
    mask = valid.astype(np.float32)
    out = [cv2.resize(np.where(valid, c, 0.0).astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
           for c in flow]
    coverage = cv2.resize(mask, (width, height), interpolation=cv2.INTER_AREA)
    valid_out = coverage >= 1.0 - 1e-5
    flow_out = np.stack([out[0] * (width / w), out[1] * (height / h)])
    return np.where(valid_out, flow_out, 0.0).astype(np.float32), valid_out


def gt_flow_at_size(depth_i: np.ndarray, pose_i: np.ndarray, pose_j: np.ndarray, K: np.ndarray,
                    width: int, height: int, depth_j: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """GT flow at (width, height), e.g. 300x94: `gt_flow` at native size, then `resize_flow`.

    K is the native intrinsics (of depth_i's size). This is the one GT that flow EPE is measured
    against at the frame-store resolution.
    """
    flow, valid = gt_flow(depth_i, pose_i, pose_j, K, depth_j)
    return resize_flow(flow, valid, width, height)


def sequence_gt_flow(root: Path, sequence: str, i: int, j: int, width: int | None = None,
                     height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """GT flow frame i -> j of a rendered sequence under `root`, at native size or (width, height)."""
    from pipeline.datasets.kitti import open_sequence

    seq = open_sequence(Path(root), sequence)
    if seq.poses is None:
        raise InputError(f"{root}/poses/{sequence}.txt: poses are needed for GT flow")
    depth = load_depth(root, sequence, [i, j])
    K = seq.camera[:, :3]
    if width is None or height is None:
        return gt_flow(depth[0], seq.poses[i], seq.poses[j], K, depth[1])
    return gt_flow_at_size(depth[0], seq.poses[i], seq.poses[j], K, width, height, depth[1])

