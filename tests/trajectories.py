"""Trajectories the metric, evaluator and report tests drive along: exact, analytic, in KITTI's camera frame."""

from __future__ import annotations

import numpy as np


def straight(n: int, step: float = 1.0) -> np.ndarray:
    """(n, 4, 4) camera driving straight ahead (+z), `step` metres per frame."""
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, 2, 3] = step * np.arange(n)
    return poses


def yaw(angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about the camera's y axis (heading for a KITTI camera)."""
    c, s = np.cos(angle), np.sin(angle)
    rot = np.zeros(np.shape(angle) + (3, 3))
    rot[..., 0, 0], rot[..., 0, 2], rot[..., 1, 1], rot[..., 2, 0], rot[..., 2, 2] = c, s, 1.0, -s, c
    return rot


def drive(n: int = 1100) -> np.ndarray:
    """(n, 4, 4) planar drive, 1 m a frame along the heading, slowly turning (0.5 sin(k / 120) rad)."""
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, :3, :3] = yaw(0.5 * np.sin(np.arange(n) / 120.0))
    poses[1:, :3, 3] = np.cumsum(poses[:-1, :3, 2], axis=0)
    return poses


def turning(yaws_deg: np.ndarray, step: float = 1.0) -> np.ndarray:
    """(n + 1, 4, 4) drive whose frame k+1 is `step` m ahead of frame k, turned by yaws_deg[k] (right positive)."""
    motions = np.repeat(np.eye(4)[None], len(yaws_deg), axis=0)
    motions[:, :3, :3] = yaw(np.radians(np.asarray(yaws_deg, dtype=np.float64)))
    motions[:, 2, 3] = step
    poses = [np.eye(4)]
    for motion in motions:
        poses.append(poses[-1] @ motion)
    return np.stack(poses)
