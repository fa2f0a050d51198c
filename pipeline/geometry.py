"""Camera geometry and SE(3): the one definition of a pose target and its inverse.

Conventions (KITTI's):
- A pose is a camera-to-world rigid transform, 4x4 homogeneous (KITTI files store its top 3x4
  rows). Camera axes: x right, y down, z forward. Metres, radians.
- The relative motion of a pair (i, j) is ``T = inv(P_i) @ P_j``: frame j's camera expressed in
  frame i's camera. Chaining ``P_j = P_i @ T`` is its exact inverse.
- A pose *target* (what the networks regress and the flow store keeps as ``pose_rel``) is
  ``[tx, ty, tz, a, b, c]``: translation in metres, then Euler angles in radians with
  ``R = Rz(a) @ Ry(b) @ Rx(c)`` (ZYX, as the published LS-VO code). The quaternion option is
  ``[tx, ty, tz, qw, qx, qy, qz]`` with qw >= 0.

All functions are vectorised over leading batch dimensions and work on float64 numpy arrays.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Rotation = Literal["euler", "quaternion"]
TARGET_SIZE: dict[str, int] = {"euler": 6, "quaternion": 7}


def to_homogeneous(pose: np.ndarray) -> np.ndarray:
    """(..., 3, 4) or (..., 4, 4) -> (..., 4, 4) with the bottom row [0, 0, 0, 1]."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-2:] == (4, 4):
        return pose.copy()
    if pose.shape[-2:] != (3, 4):
        raise ValueError(f"pose must be (...,3,4) or (...,4,4), got {pose.shape}")
    out = np.zeros(pose.shape[:-2] + (4, 4))
    out[..., :3, :] = pose
    out[..., 3, 3] = 1.0
    return out


def invert(pose: np.ndarray) -> np.ndarray:
    """Exact rigid inverse of (..., 4, 4) transforms: [R^T | -R^T t]."""
    pose = to_homogeneous(pose)
    rot_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    out = np.zeros_like(pose)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, pose[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_pose(pose_i: np.ndarray, pose_j: np.ndarray) -> np.ndarray:
    """Motion of frame j in frame i's camera: inv(P_i) @ P_j, (..., 4, 4)."""
    return invert(pose_i) @ to_homogeneous(pose_j)


def chain(motions: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
    """Absolute poses from relative motions: P_0 = first (identity), P_k = P_{k-1} @ T_k.

    motions: (N, 4, 4) or (N, 3, 4). Returns (N + 1, 4, 4).
    """
    motions = to_homogeneous(motions)
    poses = np.empty((len(motions) + 1, 4, 4))
    poses[0] = np.eye(4) if first is None else to_homogeneous(first)
    for k, motion in enumerate(motions):
        poses[k + 1] = poses[k] @ motion
    return poses


def euler_zyx_to_matrix(angles: np.ndarray) -> np.ndarray:
    """(..., 3) angles [a, b, c] -> (..., 3, 3) R = Rz(a) Ry(b) Rx(c)."""
    angles = np.asarray(angles, dtype=np.float64)
    ca, cb, cc = np.cos(angles[..., 0]), np.cos(angles[..., 1]), np.cos(angles[..., 2])
    sa, sb, sc = np.sin(angles[..., 0]), np.sin(angles[..., 1]), np.sin(angles[..., 2])
    rot = np.empty(angles.shape[:-1] + (3, 3))
    rot[..., 0, 0] = ca * cb
    rot[..., 0, 1] = ca * sb * sc - sa * cc
    rot[..., 0, 2] = ca * sb * cc + sa * sc
    rot[..., 1, 0] = sa * cb
    rot[..., 1, 1] = sa * sb * sc + ca * cc
    rot[..., 1, 2] = sa * sb * cc - ca * sc
    rot[..., 2, 0] = -sb
    rot[..., 2, 1] = cb * sc
    rot[..., 2, 2] = cb * cc
    return rot


def matrix_to_euler_zyx(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) [a, b, c] with b in [-pi/2, pi/2]; inverse of euler_zyx_to_matrix."""
    rot = np.asarray(rot, dtype=np.float64)
    b = np.arcsin(np.clip(-rot[..., 2, 0], -1.0, 1.0))
    a = np.arctan2(rot[..., 1, 0], rot[..., 0, 0])
    c = np.arctan2(rot[..., 2, 1], rot[..., 2, 2])
    return np.stack([a, b, c], axis=-1)


def matrix_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit quaternion [w, x, y, z] with w >= 0."""
    rot = np.asarray(rot, dtype=np.float64)
    m = rot
    # Shepperd's method through the largest of four candidate magnitudes, vectorised.
    cands = np.stack(
        [
            1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        axis=-1,
    )
    best = np.argmax(cands, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(cands, best[..., None], -1)[..., 0], 1e-300)) * 2
    w = np.where(best == 0, s / 4, 0.0)
    x = np.where(best == 1, s / 4, 0.0)
    y = np.where(best == 2, s / 4, 0.0)
    z = np.where(best == 3, s / 4, 0.0)
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    w = np.select([best == 1, best == 2, best == 3], [d21 / s, d02 / s, d10 / s], w)
    x = np.select([best == 0, best == 2, best == 3], [d21 / s, s01 / s, s02 / s], x)
    y = np.select([best == 0, best == 1, best == 3], [d02 / s, s01 / s, s12 / s], y)
    z = np.select([best == 0, best == 1, best == 2], [d10 / s, s02 / s, s12 / s], z)
    quat = np.stack([w, x, y, z], axis=-1)
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    return np.where(quat[..., :1] < 0, -quat, quat)


def quaternion_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion [w, x, y, z] (normalised here) -> (..., 3, 3)."""
    quat = np.asarray(quat, dtype=np.float64)
    w, x, y, z = np.moveaxis(quat / np.linalg.norm(quat, axis=-1, keepdims=True), -1, 0)
    rot = np.empty(quat.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - w * z)
    rot[..., 0, 2] = 2 * (x * z + w * y)
    rot[..., 1, 0] = 2 * (x * y + w * z)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - w * x)
    rot[..., 2, 0] = 2 * (x * z - w * y)
    rot[..., 2, 1] = 2 * (y * z + w * x)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


MIRROR_SIGNS = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])
"""Signs that mirror an Euler target [tx, ty, tz, a, b, c] left-right (see `mirror_target`)."""


def mirror_target(target: np.ndarray) -> np.ndarray:
    """The Euler target (..., 6) of the same motion seen in a left-right mirrored camera.

    Mirroring is M = diag(-1, 1, 1) on camera coordinates: the motion becomes M T M, so t -> (-tx, ty,
    tz) and, with R = Rz(a) Ry(b) Rx(c) and M Rk(theta) M = Rk(-theta) for k = z, y, Rx(c) for x,
    (a, b, c) -> (-a, -b, c). Exact for a camera whose principal point is the image centre.
    """
    return np.asarray(target) * MIRROR_SIGNS


def pose_to_target(motion: np.ndarray, rotation: Rotation = "euler") -> np.ndarray:
    """(..., 4, 4) or (..., 3, 4) relative motion -> (..., 6) [t, euler] or (..., 7) [t, quat]."""
    motion = to_homogeneous(motion)
    trans = motion[..., :3, 3]
    if rotation == "euler":
        rot = matrix_to_euler_zyx(motion[..., :3, :3])
    elif rotation == "quaternion":
        rot = matrix_to_quaternion(motion[..., :3, :3])
    else:
        raise ValueError(f"unknown rotation parameterisation {rotation!r}")
    return np.concatenate([trans, rot], axis=-1)


def target_to_pose(target: np.ndarray, rotation: Rotation | None = None) -> np.ndarray:
    """Inverse of pose_to_target: (..., 6) or (..., 7) -> (..., 4, 4). Size picks the rotation."""
    target = np.asarray(target, dtype=np.float64)
    rotation = rotation or ("euler" if target.shape[-1] == 6 else "quaternion")
    if target.shape[-1] != TARGET_SIZE[rotation]:
        raise ValueError(f"{rotation} target needs {TARGET_SIZE[rotation]} values, got {target.shape}")
    out = np.zeros(target.shape[:-1] + (4, 4))
    if rotation == "euler":
        out[..., :3, :3] = euler_zyx_to_matrix(target[..., 3:])
    else:
        out[..., :3, :3] = quaternion_to_matrix(target[..., 3:])
    out[..., :3, 3] = target[..., :3]
    out[..., 3, 3] = 1.0
    return out


def pair_targets(poses: np.ndarray, pairs: np.ndarray, rotation: Rotation = "euler") -> np.ndarray:
    """Targets of frame pairs: poses (N, 3|4, 4) absolute, pairs (M, 2) indices -> (M, 6|7)."""
    poses = to_homogeneous(poses)
    pairs = np.asarray(pairs)
    return pose_to_target(relative_pose(poses[pairs[:, 0]], poses[pairs[:, 1]]), rotation)


def trajectory_from_targets(
    targets: np.ndarray, first: np.ndarray | None = None, rotation: Rotation | None = None
) -> np.ndarray:
    """Chain (N, 6|7) predicted targets into (N + 1, 4, 4) absolute poses."""
    return chain(target_to_pose(targets, rotation), first)


def scale_intrinsics(camera: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics (3, 3) or projection (3, 4) of an image resized by (sx, sy) in x and y.

    Pixel centres follow OpenCV's resize: u' = (u + 0.5) sx - 0.5.
    """
    camera = np.asarray(camera, dtype=np.float64)
    out = camera.copy()
    out[0] = sx * camera[0] + (0.5 * sx - 0.5) * camera[2]
    out[1] = sy * camera[1] + (0.5 * sy - 0.5) * camera[2]
    return out
