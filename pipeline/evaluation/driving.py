"""How a drive moves from frame to frame: the figures that tell whether the synthetic world drives like KITTI.

A drive is its camera-to-world poses ``P_k`` (N, 4, 4) at ``fps``. Every figure is read off the motion of
frame k+1 in camera k, ``M_k = inv(P_k) P_{k+1} = [R | t]``, in camera axes (x right, y down, z forward):

* step ``s = |t|`` (m); a frame is *stopped* when ``s < STOPPED_M``, *moving* otherwise;
* yaw, about the camera's y axis, positive to the right: ``atan2(R[0, 2], R[2, 2])``;
  pitch, about x: ``asin(-R[1, 2])``; roll, about z: ``atan2(R[1, 0], R[1, 1])`` (deg);
* ``yaw_p95_deg``: the 95th percentile of |yaw| over all frames; ``yaw_over_2deg_pct``: frames with |yaw| > 2;
  ``left_over_1deg_pct`` / ``right_over_1deg_pct``: frames turning left (yaw < -1) / right (yaw > 1);
* ``stopped_pct``: stopped frames;
* ``vertical_per_forward``: the median of ``t_y / t_z`` over moving frames, ``-tan`` of the camera's pitch
  to the direction of travel (negative: pitched down, as KITTI's camera is);
* ``lateral_per_yaw_m``: the median of ``t_x / yaw`` (m per radian) over moving frames turning more than
  1 deg, which grows with the camera's distance ahead of the point the vehicle turns about;
* ``pitch_p95_deg`` / ``roll_p95_deg``: the 95th percentile of |pitch| / |roll| per frame (the shake);
* ``speed_p5_kmh``, ``speed_p50_kmh``, ``speed_p95_kmh``: percentiles of ``3.6 s fps`` over moving frames;
* ``distance_km``: the sum of the steps; ``pairs``: N - 1.

Several drives pool their frames (`driving_figures` of a list), as the sequences of a split would.
``TARGETS`` holds the range a drive should fall in to drive like KITTI on each figure (the world issue's,
inside KITTI 00 + 09 + 10's own figures: tests/test_driving.py), read by the world benchmark and the report.

How an estimate follows the drive's turns (`yaw_response` of (ground truth, estimate) pairs, frames pooled):
with ``g_k`` the true and ``e_k`` the estimated yaw of frame k (deg, as above),

* ``slope``, ``bias_deg``: the least-squares line ``e = slope g + bias`` over the *turning* frames,
  ``|g_k| > TURNING_DEG``: slope 1 and bias 0 follow every turn; slope < 1 under-turns; a bias turns one
  way whatever the road does (a network that learned the mean training motion);
* ``straight_yaw_deg``: the mean of ``e_k`` over the *straight* frames, ``|g_k| < STRAIGHT_DEG``: how far
  the estimate turns per frame where the road runs straight (0 for a perfect estimate).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.errors import InputError
from pipeline.geometry import relative_pose

STOPPED_M = 0.05
TURNING_DEG, STRAIGHT_DEG = 1.0, 0.25
FIGURES: tuple[str, ...] = (
    "yaw_p95_deg", "yaw_over_2deg_pct", "left_over_1deg_pct", "right_over_1deg_pct", "stopped_pct",
    "vertical_per_forward", "lateral_per_yaw_m", "pitch_p95_deg", "roll_p95_deg",
    "speed_p5_kmh", "speed_p50_kmh", "speed_p95_kmh", "distance_km", "pairs",
)

# figure -> (low, high) a drive should fall in to drive like KITTI (None: no bound on that side)
TARGETS: dict[str, tuple[float | None, float | None]] = {
    "yaw_p95_deg": (2.2, None), "yaw_over_2deg_pct": (6.0, None), "left_over_1deg_pct": (4.0, None),
    "right_over_1deg_pct": (4.0, None), "stopped_pct": (None, 3.0), "vertical_per_forward": (-0.03, -0.008),
    "lateral_per_yaw_m": (0.7, 1.6), "pitch_p95_deg": (0.2, None), "roll_p95_deg": (0.15, None),
}


def meets(figure: str, value: float) -> bool:
    """Whether `value` lies in the figure's target range (always, where there is none; never when NaN)."""
    low, high = TARGETS.get(figure, (None, None))
    return not math.isnan(value) and (low is None or value >= low) and (high is None or value <= high)


def target_text(figure: str) -> str:
    """The figure's range as text: '>= 2.2', '<= 3.0', '-0.03 .. -0.008', or '-' without one."""
    low, high = TARGETS.get(figure, (None, None))
    if low is None and high is None:
        return "-"
    return f">= {low}" if high is None else f"<= {high}" if low is None else f"{low} .. {high}"


def frame_motions(poses: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses -> (N - 1, 4, 4) motions of frame k+1 in camera k."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise InputError(f"a drive needs at least 2 poses of shape (4, 4), got an array of shape {poses.shape}")
    return relative_pose(poses[:-1], poses[1:])


def yaw_deg(motions: np.ndarray) -> np.ndarray:
    """(M, 4, 4) frame motions -> (M,) yaw about the camera's y axis (deg, positive to the right)."""
    return np.degrees(np.arctan2(motions[:, 0, 2], motions[:, 2, 2]))


def driving_figures(drives: Sequence[np.ndarray], fps: float = 10.0) -> dict[str, float]:
    """The module's figures of one or several drives (each (N, 4, 4)), frames pooled."""
    motions = np.concatenate([frame_motions(poses) for poses in drives])
    rot, t = motions[:, :3, :3], motions[:, :3, 3]
    step = np.linalg.norm(t, axis=1)
    yaw = yaw_deg(motions)
    pitch = np.degrees(np.arcsin(np.clip(-rot[:, 1, 2], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(rot[:, 1, 0], rot[:, 1, 1]))
    moving = step >= STOPPED_M
    forward = moving & (t[:, 2] > 0)
    turning = moving & (np.abs(yaw) > 1.0)
    speed = 3.6 * fps * step[moving]

    def median(values: np.ndarray) -> float:
        return float(np.median(values)) if len(values) else float("nan")

    def percentile(values: np.ndarray, q: float) -> float:
        return float(np.percentile(values, q)) if len(values) else float("nan")

    return {
        "yaw_p95_deg": percentile(np.abs(yaw), 95),
        "yaw_over_2deg_pct": 100 * float(np.mean(np.abs(yaw) > 2.0)),
        "left_over_1deg_pct": 100 * float(np.mean(yaw < -1.0)),
        "right_over_1deg_pct": 100 * float(np.mean(yaw > 1.0)),
        "stopped_pct": 100 * float(np.mean(~moving)),
        "vertical_per_forward": median(t[forward, 1] / t[forward, 2]),
        "lateral_per_yaw_m": median(t[turning, 0] / np.radians(yaw[turning])),
        "pitch_p95_deg": percentile(np.abs(pitch), 95),
        "roll_p95_deg": percentile(np.abs(roll), 95),
        "speed_p5_kmh": percentile(speed, 5),
        "speed_p50_kmh": percentile(speed, 50),
        "speed_p95_kmh": percentile(speed, 95),
        "distance_km": float(step.sum()) / 1000,
        "pairs": float(len(motions)),
    }


@dataclass(frozen=True)
class YawResponse:
    """How an estimate's per-frame yaw follows the truth's (module docstring): the fit over `turning`
    frames (None unless their true yaws differ), the mean over `straight` frames (None without any)."""

    turning: int
    slope: float | None
    bias_deg: float | None
    straight: int
    straight_yaw_deg: float | None


def yaw_response(pairs: Sequence[tuple[np.ndarray, np.ndarray]], step: int = 1) -> YawResponse:
    """The YawResponse of (ground truth (N, 4, 4), estimate (N, 4, 4)) pairs, frames pooled; poses `step`
    recording frames apart (a d2 variant: 2) give yaws per recording frame (each pair's divided by `step`),
    so the thresholds and the numbers mean the same on every variant."""
    true, estimated = [], []
    for gt, est in pairs:
        if np.shape(gt) != np.shape(est):
            raise InputError(f"ground truth of shape {np.shape(gt)} and estimate of shape {np.shape(est)} differ")
        true.append(yaw_deg(frame_motions(gt)) / step)
        estimated.append(yaw_deg(frame_motions(est)) / step)
    g, e = np.concatenate(true), np.concatenate(estimated)
    turning, straight = np.abs(g) > TURNING_DEG, np.abs(g) < STRAIGHT_DEG
    slope = bias = None
    if turning.sum() >= 2 and np.ptp(g[turning]) > 1e-6:  # a line needs true yaws that differ
        slope, bias = (float(v) for v in np.polyfit(g[turning], e[turning], 1))
    return YawResponse(int(turning.sum()), slope, bias, int(straight.sum()),
                       float(np.mean(e[straight])) if straight.any() else None)
