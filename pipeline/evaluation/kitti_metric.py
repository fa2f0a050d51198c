"""The KITTI odometry metric, as the official devkit (``evaluate_odometry.cpp``) computes it.

Poses are camera-to-world (N, 4, 4) (or (N, 3, 4)); no alignment and no scale correction.

* Distance ``d_k`` is cumulative path length along the ground truth only.
* Segments start at every 10th frame ``a``; for each nominal length ``L`` in 100, 200, ..., 800 m the
  segment ends at the first frame ``b`` with ``d_b > d_a + L`` (strict). No such frame: skipped.
* Error pose ``E = inv(inv(Est_a) Est_b) @ (inv(GT_a) GT_b)``;
  ``r = acos(clamp((trace(R_E) - 1) / 2, -1, 1)) / L`` (rad/m), ``t = ||t_E|| / L`` (m/m).
* Speed ``v = L / (dt (b - a + 1))`` with ``dt = 1 / fps`` (the devkit hard-codes 0.1 s).
* Headline numbers: plain mean over all segments of all sequences pooled. Per-length rows
  (``|len - L| < 1``) and per-speed rows (bins 2, 4, ..., 24 m/s, ``|v - s| < 2``, overlapping) exist
  only with at least 3 segments (the devkit's ``num > 2.5``).

Two arithmetic modes:

* ``"float64"``: everything in double precision (numpy's pairwise sums).
* ``"devkit"``: the devkit's own mix. Its ``Matrix`` class is double (``typedef double FLOAT`` in
  libviso2's matrix.h), so poses, inverses and products stay float64; what it keeps in ``float`` is
  replayed in float32: step lengths and their running sum, the diagonal of E and its sum, ``d``,
  ``acos``, ``||t_E||``, the division by L, speeds, and the sequential sums behind every mean.
  This reproduces the devkit's printed digits and segment counts.

Secondary numbers (always float64, clearly not the KITTI metric): per-frame relative pose RMSE
between consecutive poses, and ATE (position RMSE) without alignment, and after SE(3) / Sim(3)
Umeyama alignment.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.geometry import to_homogeneous
from pipeline.io import atomic_path

Mode = Literal["float64", "devkit"]
Alignment = Literal["none", "se3", "sim3"]
MODES: tuple[str, ...] = ("float64", "devkit")
LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
SPEEDS_MPS: tuple[float, ...] = tuple(float(s) for s in range(2, 25, 2))
STEP_FRAMES = 10
MIN_SEGMENTS = 3
RAD_TO_DEG = 180.0 / math.pi


@dataclass(frozen=True)
class SegmentErrors:
    """Per-segment errors of one sequence, in the devkit's order (start frame, then length).

    All arrays (S,): ``first``/``last`` frame indices, nominal ``length`` (m), ``t_err`` (m/m),
    ``r_err`` (rad/m), ``speed`` (m/s). Float arrays are float32 in devkit mode.
    """

    first: np.ndarray
    last: np.ndarray
    length: np.ndarray
    t_err: np.ndarray
    r_err: np.ndarray
    speed: np.ndarray
    mode: str

    def __len__(self) -> int:
        return len(self.first)


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"unknown metric mode {mode!r} (choose from {', '.join(MODES)})")


def _check_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt, est = to_homogeneous(gt), to_homogeneous(est)
    if gt.ndim != 3 or est.ndim != 3 or len(gt) != len(est):
        raise InputError(f"pose count mismatch: {len(gt)} ground-truth poses, {len(est)} estimated poses")
    for name, poses in (("ground-truth", gt), ("estimated", est)):
        finite = np.isfinite(poses).all(axis=(1, 2))
        if not finite.all():
            raise InputError(f"{name} poses contain non-finite values (first at pose {np.argmin(finite)})")
    return gt, est


def trajectory_distances(gt: np.ndarray, mode: Mode = "float64") -> np.ndarray:
    """(N, 4, 4) poses -> (N,) cumulative path length d_k = sum_{i<k} ||p_{i+1} - p_i|| (m).

    Devkit mode: each difference is rounded to float32, then squared, summed, square-rooted and
    accumulated sequentially in float32, as ``trajectoryDistances`` does.
    """
    _check_mode(mode)
    position = to_homogeneous(gt)[:, :3, 3]
    delta = position[:-1] - position[1:]
    if mode == "devkit":
        d = delta.astype(np.float32)
        step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        return np.concatenate([np.zeros(1, np.float32), np.cumsum(step, dtype=np.float32)])
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(delta, axis=1))])


def segment_errors(gt: np.ndarray, est: np.ndarray, mode: Mode = "float64", fps: float = 10.0) -> SegmentErrors:
    """KITTI segment errors of one sequence: gt, est (N, 3|4, 4) camera-to-world -> SegmentErrors.

    See the module docstring for the formulas. fps only changes the speeds.
    """
    _check_mode(mode)
    gt, est = _check_pair(gt, est)
    real = np.float32 if mode == "devkit" else np.float64
    dist = trajectory_distances(gt, mode)
    starts = np.arange(0, len(gt), STEP_FRAMES)
    lengths = np.asarray(LENGTHS_M, dtype=real)
    # First frame b with d_b > d_a + L: dist is non-decreasing, so a right-sided search finds it.
    threshold = dist[starts][:, None] + lengths[None, :]
    last = np.searchsorted(dist, threshold.ravel(), side="right").reshape(threshold.shape)
    valid = last < len(gt)
    first = np.broadcast_to(starts[:, None], valid.shape)[valid]
    last = last[valid]
    length = np.broadcast_to(lengths[None, :], valid.shape)[valid]

    delta_gt = np.linalg.inv(gt[first]) @ gt[last]
    delta_est = np.linalg.inv(est[first]) @ est[last]
    error = np.linalg.inv(delta_est) @ delta_gt

    # Devkit: float a, b, c; d = 0.5 * (a + b + c - 1.0) with the sum in float and the rest in double,
    # stored as float; acosf (here: double acos rounded to float, i.e. correctly rounded).
    diag = np.diagonal(error[:, :3, :3], axis1=1, axis2=2).astype(real)
    trace = diag[:, 0] + diag[:, 1] + diag[:, 2]
    cos = (0.5 * (trace.astype(np.float64) - 1.0)).astype(real)
    r_err = np.arccos(np.clip(cos, -1.0, 1.0).astype(np.float64)).astype(real) / length
    t = error[:, :3, 3].astype(real)
    t_err = np.sqrt(t[:, 0] * t[:, 0] + t[:, 1] * t[:, 1] + t[:, 2] * t[:, 2]) / length
    frames = (last - first + 1).astype(np.float64)
    speed = (length.astype(np.float64) / ((1.0 / fps) * frames)).astype(real)
    return SegmentErrors(first, last, length, t_err, r_err, speed, mode)


def _mean(values: np.ndarray, mode: str) -> float:
    """Plain mean; devkit mode sums sequentially in float32 and divides by a float32 count."""
    if mode == "devkit":
        total = np.cumsum(values, dtype=np.float32)[-1]
        return float(total / np.float32(len(values)))
    return float(np.mean(values))


def _row(errors: SegmentErrors, mask: np.ndarray) -> dict | None:
    """Means of the selected segments, or None below MIN_SEGMENTS."""
    if mask.sum() < MIN_SEGMENTS:
        return None
    t = _mean(errors.t_err[mask], errors.mode)
    r = _mean(errors.r_err[mask], errors.mode)
    return {"segments": int(mask.sum()), "t_err_pct": 100.0 * t, "r_err_deg_per_m": RAD_TO_DEG * r}


def _concatenate(errors: Sequence[SegmentErrors]) -> SegmentErrors:
    modes = {e.mode for e in errors}
    if not errors:
        raise ValueError("nothing to pool: give at least one SegmentErrors")
    if len(modes) != 1:
        raise ValueError(f"cannot pool segment errors of different modes {sorted(modes)}")
    fields = ("first", "last", "length", "t_err", "r_err", "speed")
    return SegmentErrors(*(np.concatenate([getattr(e, f) for e in errors]) for f in fields), mode=modes.pop())


def summarize(*errors: SegmentErrors) -> dict:
    """Pool segment errors (in the given order) into the KITTI summary.

    Returns {"segments", "t_err_pct", "r_err_deg_per_m", "r_err_rad_per_m", "per_length": [...],
    "per_speed": [...]}: t_err_pct = 100 mean(t_err), r_err_* = mean(r_err) in deg/m and rad/m;
    per_length rows {"length_m", "segments", "t_err_pct", "r_err_deg_per_m"} for segments with
    |len - L| < 1, per_speed rows {"speed_kmh", ...} for |v - s| < 2 m/s, s = 2, 4, ..., 24 (speed_kmh
    = 3.6 s); rows with under 3 segments are left out. No segment at all: the means are None.
    """
    pooled = _concatenate(errors)
    out: dict = {"segments": len(pooled), "t_err_pct": None, "r_err_deg_per_m": None, "r_err_rad_per_m": None}
    if len(pooled):
        r = _mean(pooled.r_err, pooled.mode)
        t = _mean(pooled.t_err, pooled.mode)
        out.update(t_err_pct=100.0 * t, r_err_deg_per_m=RAD_TO_DEG * r, r_err_rad_per_m=r)
    real = pooled.length.dtype.type
    out["per_length"] = [
        {"length_m": length, **row}
        for length in LENGTHS_M
        if (row := _row(pooled, np.abs(pooled.length - real(length)) < 1.0)) is not None
    ]
    out["per_speed"] = [
        {"speed_kmh": 3.6 * speed, **row}
        for speed in SPEEDS_MPS
        if (row := _row(pooled, np.abs(pooled.speed - real(speed)) < 2.0)) is not None
    ]
    return out


def umeyama(source: np.ndarray, target: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (Umeyama 1991): target ~ s R source + t for (N, 3) point sets.

    Returns R (3, 3), t (3,), s (1 when with_scale is False; 1 too when source has no spread).
    """
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    src, dst = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(dst.T @ src / len(source))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    rot = u @ sign @ vt
    variance = float(np.mean(np.sum(src * src, axis=1)))
    scale = float(np.trace(np.diag(d) @ sign) / variance) if with_scale and variance > 0 else 1.0
    return rot, mu_t - scale * rot @ mu_s, scale


def position_errors(gt: np.ndarray, est: np.ndarray, align: Alignment = "none") -> np.ndarray:
    """(N,) ||p_gt - p_est|| in metres, with est's positions optionally aligned first (SE(3) or Sim(3))."""
    gt, est = _check_pair(gt, est)
    p_gt, p_est = gt[:, :3, 3], est[:, :3, 3]
    if align != "none":
        rot, trans, scale = umeyama(p_est, p_gt, with_scale=align == "sim3")
        p_est = scale * p_est @ rot.T + trans
    return np.linalg.norm(p_gt - p_est, axis=1)


def relative_pose_errors(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame relative pose errors of consecutive poses: (N-1,) translation (m), (N-1,) rotation (deg).

    E_k = inv(inv(Est_k) Est_{k+1}) (inv(GT_k) GT_{k+1}); ||t_E|| and acos((trace R_E - 1) / 2).
    """
    gt, est = _check_pair(gt, est)
    motion_gt = np.linalg.inv(gt[:-1]) @ gt[1:]
    motion_est = np.linalg.inv(est[:-1]) @ est[1:]
    error = np.linalg.inv(motion_est) @ motion_gt
    cos = 0.5 * (np.trace(error[:, :3, :3], axis1=1, axis2=2) - 1.0)
    return np.linalg.norm(error[:, :3, 3], axis=1), RAD_TO_DEG * np.arccos(np.clip(cos, -1.0, 1.0))


def _rmse(values: Sequence[np.ndarray]) -> float | None:
    joined = np.concatenate(values)
    return float(np.sqrt(np.mean(joined**2))) if len(joined) else None


def frame_errors(gt: np.ndarray, est: np.ndarray) -> dict[str, np.ndarray]:
    """Float64 per-frame errors of one sequence behind the secondary numbers, keyed by their name.

    rpe_t_rmse_m / rpe_r_rmse_deg: relative pose errors of consecutive poses (N-1,);
    ate_unaligned_rmse_m: position errors (N,) with NO alignment (both trajectories as given);
    ate_se3_rmse_m / ate_sim3_rmse_m: after Umeyama SE(3) / Sim(3) alignment of est onto gt.
    """
    rpe_t, rpe_r = relative_pose_errors(gt, est)
    errors = {"rpe_t_rmse_m": rpe_t, "rpe_r_rmse_deg": rpe_r}
    for align, key in (("none", "ate_unaligned_rmse_m"), ("se3", "ate_se3_rmse_m"), ("sim3", "ate_sim3_rmse_m")):
        errors[key] = position_errors(gt, est, align)
    return errors


def secondary_metrics(*errors: dict[str, np.ndarray]) -> dict[str, float | None]:
    """RMSE of each frame_errors entry over all frames of the given sequences (each aligned alone)."""
    return {key: _rmse([e[key] for e in errors]) for key in errors[0]}


def evaluate_sequences(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]], mode: Mode = "float64", fps: float = 10.0
) -> dict:
    """Evaluate {name: (gt, est)} trajectories; pooled in sorted name order (the devkit's 00..21).

    Returns {"mode", "fps", "segments", "t_err_pct", "r_err_deg_per_m", "r_err_rad_per_m",
    "per_length", "per_speed", secondary metrics..., "sequences": {name: {same fields}}} (see
    summarize and frame_errors). A sequence under 100 m has segments 0 and None means.
    """
    _check_mode(mode)
    if not pairs:
        raise InputError("no sequences to evaluate")
    names = sorted(pairs)
    checked = {}
    for name in names:
        try:
            checked[name] = _check_pair(*pairs[name])
        except InputError as error:
            raise InputError(f"sequence {name}: {error}") from None
    segments = {name: segment_errors(*checked[name], mode=mode, fps=fps) for name in names}
    frames = {name: frame_errors(*checked[name]) for name in names}
    result = {"mode": mode, "fps": fps, **summarize(*segments.values()), **secondary_metrics(*frames.values())}
    result["sequences"] = {name: {**summarize(segments[name]), **secondary_metrics(frames[name])} for name in names}
    return result


def load_pairs(gt: Path, est: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read (gt, est) pose pairs: two KITTI pose files (named by gt's stem), or two folders of NN.txt.

    Folders are matched by file name; any estimate without ground truth, or no match at all, is an
    InputError listing the names. Ground truth without an estimate is ignored (as the devkit does).
    A pose-count mismatch is an InputError naming both files and both counts.
    """
    gt, est = Path(gt), Path(est)
    if gt.is_dir() != est.is_dir():
        raise InputError(f"{gt} and {est}: give two pose files or two folders of NN.txt, not one of each")
    if gt.is_dir():
        gt_files = {p.stem: p for p in sorted(gt.glob("*.txt"))}
        est_files = {p.stem: p for p in sorted(est.glob("*.txt"))}
        unmatched = sorted(set(est_files) - set(gt_files))
        if unmatched or not est_files:
            raise InputError(
                f"{est}: estimates without ground truth in {gt}: {', '.join(unmatched) or 'no NN.txt files at all'}"
            )
        files = {name: (gt_files[name], est_files[name]) for name in est_files}
    else:
        files = {gt.stem: (gt, est)}
    pairs = {}
    for name, (gt_file, est_file) in files.items():
        gt_poses, est_poses = read_poses(gt_file), read_poses(est_file)
        if len(gt_poses) != len(est_poses):
            raise InputError(f"{est_file}: {len(est_poses)} poses, but {gt_file} has {len(gt_poses)}")
        pairs[name] = (gt_poses, est_poses)
    return pairs


def write_evaluation(path: Path, evaluation: dict) -> None:
    """Write an evaluation dict as JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(evaluation, indent=2) + "\n")


def read_evaluation(path: Path) -> dict:
    """Read an evaluation JSON written by write_evaluation; InputError if missing or malformed."""
    path = Path(path)
    try:
        evaluation = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: evaluation file not found") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(evaluation, dict) or "t_err_pct" not in evaluation or "sequences" not in evaluation:
        raise InputError(f"{path}: not a KITTI evaluation (no t_err_pct/sequences)")
    return evaluation


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def format_table(evaluation: dict) -> str:
    """Terminal table of an evaluation: one row per sequence, then the pooled row."""
    header = f"{'sequence':<10}{'segments':>9}{'t_err [%]':>11}{'r_err [deg/m]':>15}{'ATE [m]':>10}"
    rows = [header, "-" * len(header)]
    entries = [*evaluation["sequences"].items(), ("all", evaluation)]
    for name, entry in entries:
        rows.append(
            f"{name:<10}{entry['segments']:>9d}{_cell(entry['t_err_pct'], 4):>11}"
            f"{_cell(entry['r_err_deg_per_m'], 6):>15}{_cell(entry.get('ate_unaligned_rmse_m'), 2):>10}"
        )
    rows.insert(len(rows) - 1, "-" * len(header))
    rows.append(f"mode {evaluation['mode']}; KITTI segment metric, no alignment; ATE = position RMSE, no alignment")
    return "\n".join(rows)
