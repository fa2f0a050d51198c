"""Ground-truth depth and optical flow of the synthetic world.

Depth is stored per sequence in ``sequences/NN/gt_depth.h5``: dataset ``depth`` (N, H, W) float16,
z-depth in metres of each pixel centre, inf where the ray sees the sky; gzip-compressed with the
shuffle filter, one frame per chunk. Flow from frame i to any frame j is not stored: `gt_flow`
computes it exactly from depth_i, the two poses and K, so the d1/d2/d3 variants all share it.
`gt_flow_at_size` is the one way to get it at another resolution (e.g. 300x94 for the flow EPE).
"""

from __future__ import annotations

from pathlib import Path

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


def _sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """image (H, W) at float pixel coordinates (u, v) inside [0, W-1] x [0, H-1]."""
    h, w = image.shape
    u0 = np.clip(np.floor(u).astype(np.int64), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, h - 2)
    fu, fv = u - u0, v - v0
    top = image[v0, u0] * (1 - fu) + image[v0, u0 + 1] * fu
    bottom = image[v0 + 1, u0] * (1 - fu) + image[v0 + 1, u0 + 1] * fu
    return top * (1 - fv) + bottom * fv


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
    depth_i = np.asarray(depth_i, dtype=np.float64)
    h, w = depth_i.shape
    K = np.asarray(K, dtype=np.float64)[:3, :3]
    motion = relative_pose(pose_j, pose_i)  # frame i's camera in frame j's
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    finite = np.isfinite(depth_i) & (depth_i > 0)
    z = np.where(finite, depth_i, 1.0)
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    points = rays * z.ravel()
    moved = motion[:3, :3] @ points + motion[:3, 3:4]
    zj = moved[2]
    in_front = zj > 1e-6
    proj = K @ (moved / np.where(in_front, zj, 1.0))
    uj, vj = proj[0].reshape(h, w), proj[1].reshape(h, w)
    valid = finite & in_front.reshape(h, w) & (uj >= 0) & (uj <= w - 1) & (vj >= 0) & (vj <= h - 1)
    if depth_j is not None:
        inverse_j = 1.0 / np.asarray(depth_j, dtype=np.float64)  # sky: 0
        seen = _sample_bilinear(inverse_j, np.where(valid, uj, 0.0), np.where(valid, vj, 0.0))
        valid &= 1.0 / zj.reshape(h, w) >= seen * (1.0 - tolerance)
    flow = np.stack([np.where(valid, uj - u, 0.0), np.where(valid, vj - v, 0.0)]).astype(np.float32)
    return flow, valid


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

