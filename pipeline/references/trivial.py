"""Trivial reference trajectories: what a method must beat to have learned anything.

* zero motion: the camera never moves (every pose is the first).
* constant velocity: every step is the same motion, the mean training pose target
  (``pipeline.geometry`` conventions: ``[tx, ty, tz, a, b, c]`` or the quaternion form).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry import to_homogeneous, trajectory_from_targets


def zero_motion(n_poses: int, first: np.ndarray | None = None) -> np.ndarray:
    """(n_poses, 4, 4) copies of `first` (identity when None)."""
    start = np.eye(4) if first is None else to_homogeneous(first)
    return np.repeat(start[None], n_poses, axis=0)


def constant_velocity(n_poses: int, mean_target: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
    """(n_poses, 4, 4) trajectory P_0 = first, P_k = P_{k-1} @ T with T = target_to_pose(mean_target).

    mean_target: (6,) or (7,) mean relative motion of the training pairs (same frame step as the
    evaluated variant), e.g. ``pair_targets(poses, pairs).mean(axis=0)``.
    """
    mean_target = np.asarray(mean_target, dtype=np.float64)
    if n_poses < 1:
        raise ValueError(f"n_poses must be at least 1, got {n_poses}")
    return trajectory_from_targets(np.tile(mean_target, (n_poses - 1, 1)), first)
