"""The KITTI odometry metric, as the official devkit (``evaluate_odometry.cpp``) computes it, with ATE and RPE.

Poses are camera-to-world (N, 4, 4) (or (N, 3, 4)). The defaults are the devkit's rules: no
alignment, 10 Hz, a segment start every 10th frame, lengths 100, 200, ..., 800 m.

* Distance ``d_k`` is cumulative path length along the ground truth only.
* Segments start at every ``start_spacing(step)``-th frame ``a`` (the devkit: every 10th); for each
  nominal length ``L`` (``LENGTHS_M`` unless given) the segment ends at the first frame ``b`` with
  ``d_b > d_a + L`` (strict). No such frame: skipped.
* Error pose ``E = inv(inv(Est_a) Est_b) @ (inv(GT_a) GT_b)``;
  ``r = acos(clamp((trace(R_E) - 1) / 2, -1, 1)) / L`` (rad/m), ``t = ||t_E|| / L`` (m/m).
* Speed ``v = L / (dt (b - a + 1))`` with ``dt = step / fps`` (the devkit hard-codes 0.1 s).
* Headline numbers, two averages, both in the result (``results.Evaluation``):
  *pooled*: plain mean over all segments of all sequences (the devkit's, the top-level
  ``t_err_pct`` / ``r_err_*``); *sequence mean*: mean over sequences of each sequence's pooled error
  (``sequence_mean``; sequences without a segment left out). Per-length rows (``|len - L| < 1``) and
  per-speed rows (bins 2, 4, ..., 24 m/s, ``|v - s| < 2``, overlapping) exist only with at least 3
  segments (the devkit's ``num > 2.5``).

Frame step: ``step = k`` says the sequences keep every k-th frame of a recording at ``fps`` (the
pipeline's d2: k = 2). The devkit's start spacing of 10 frames at 10 Hz is 1 s of driving, so a
kept sequence starts a segment every ``max(1, round(10 / k))`` kept frames (k = 2: every 5th,
the devkit's own start frames 0, 10, 20, ... of the recording), and a kept frame lasts k / fps s.

Two arithmetic modes for the KITTI metric:

* ``"float64"``: everything in double precision (numpy's pairwise sums).
* ``"devkit"``: the devkit's own mix. Its ``Matrix`` class is double (``typedef double FLOAT`` in
  libviso2's matrix.h), so poses, inverses and products stay float64; what it keeps in ``float`` is
  replayed in float32: step lengths and their running sum, the diagonal of E and its sum, ``d``,
  ``acos``, ``||t_E||``, the division by L, speeds, and the sequential sums behind every mean.
  This reproduces the devkit's printed digits and segment counts.

Alignment (``align``: none | scale | se3 | sim3, on the first ``align_frames`` poses, then
optionally ``align_origin``; see ``pipeline.evaluation.trajectory``) is applied to the estimate of
each sequence alone, before every metric: KITTI t/r, ATE and RPE. It is recorded in the result
(``settings.align``) and the similarity applied per sequence (``sequences[name].alignment``).

ATE and RPE (always float64, computed by evo; ``pipeline.evaluation.trajectory``): ``ate`` and
``rpe`` (``frames``: RPE at ``rpe_delta_frames`` frames, ``metres``: at ``rpe_delta_m`` metres of
ground-truth path), each t: statistics (m), r: statistics (deg) (``trajectory.error_statistics``:
count, rmse, mean, median, std, min, max). Pooled entries use the errors of all sequences together.

The report's fixed secondary numbers (``frame_errors`` / ``secondary_metrics``, float64, from the
estimate as given, whatever ``align`` is): RMSE of the relative pose errors of consecutive poses
(``rpe_t_rmse_m``, ``rpe_r_rmse_deg``) and ATE RMSE without alignment and after SE(3) / Sim(3)
Umeyama alignment (``ate_unaligned_rmse_m``, ``ate_se3_rmse_m``, ``ate_sim3_rmse_m``; None where the
fit is degenerate, e.g. a zero-motion estimate or a straight drive).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.errors import InputError
from pipeline.evaluation.results import (
    Alignment,
    BinErrors,
    Errors,
    Evaluation,
    KittiErrors,
    RelativeErrors,
    Rpe,
    SequenceErrors,
    SequenceMean,
    Settings,
)
from pipeline.evaluation.trajectory import (
    Method,
    align_trajectory,
    ate_errors,
    error_statistics,
    first_non_rigid,
    projected_rotations,
    rpe_errors,
)
from pipeline.geometry import to_homogeneous

Mode = Literal["float64", "devkit"]
MODES: tuple[str, ...] = ("float64", "devkit")
LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
SPEEDS_MPS: tuple[float, ...] = tuple(float(s) for s in range(2, 25, 2))
STEP_FRAMES = 10
MIN_SEGMENTS = 3
RAD_TO_DEG = 180.0 / math.pi

Bin = tuple[float, int, float, float]  # (bin centre, segments, mean t (m/m), mean r (rad/m))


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


@dataclass(frozen=True)
class Detailed:
    """Everything ``evaluate_detailed`` computed.

    result: the Evaluation (``evaluate_sequences``' return value); aligned: {name: (gt (N, 4, 4),
    aligned estimate (N, 4, 4))}; segments: {name: SegmentErrors} (the devkit's per-segment rows).
    """

    result: Evaluation
    aligned: dict[str, tuple[np.ndarray, np.ndarray]]
    segments: dict[str, SegmentErrors]


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"unknown metric mode {mode!r} (choose from {', '.join(MODES)})")


def _check_lengths(lengths: Sequence[float]) -> tuple[float, ...]:
    lengths = tuple(float(length) for length in lengths)
    if not lengths or not all(math.isfinite(length) and length > 0 for length in lengths):
        raise ValueError(f"segment lengths must be positive metres, got {list(lengths)}")
    return lengths


def _check_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt, est = to_homogeneous(gt), to_homogeneous(est)
    if gt.ndim != 3 or est.ndim != 3 or len(gt) != len(est):
        raise InputError(f"pose count mismatch: {len(gt)} ground-truth poses, {len(est)} estimated poses")
    if not len(gt):
        raise InputError("no poses")
    for name, poses in (("ground-truth", gt), ("estimated", est)):
        finite = np.isfinite(poses).all(axis=(1, 2))
        if not finite.all():
            raise InputError(f"{name} poses contain non-finite values (first at pose {np.argmin(finite)})")
        if (bad := first_non_rigid(poses)) is not None:
            raise InputError(f"{name} pose {bad} has a non-rigid rotation")
    return gt, est


def start_spacing(step: int) -> int:
    """Kept frames between segment starts for sequences keeping every `step`-th frame.

    ``max(1, round(STEP_FRAMES / step))``: the devkit's 10 frames (1 s at 10 Hz) for step 1, 5 for
    step 2 (the devkit's start frames of the full recording), 1 from step 20 on.
    """
    if step < 1:
        raise ValueError(f"step must be at least 1, got {step}")
    return max(1, round(STEP_FRAMES / step))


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


def segment_errors(
    gt: np.ndarray,
    est: np.ndarray,
    mode: Mode = "float64",
    fps: float = 10.0,
    *,
    step: int = 1,
    lengths: Sequence[float] = LENGTHS_M,
) -> SegmentErrors:
    """KITTI segment errors of one sequence: gt, est (N, 3|4, 4) camera-to-world -> SegmentErrors.

    See the module docstring for the formulas; fps and step set the speeds, step the start spacing.
    """
    _check_mode(mode)
    gt, est = _check_pair(gt, est)
    real = np.float32 if mode == "devkit" else np.float64
    dist = trajectory_distances(gt, mode)
    starts = np.arange(0, len(gt), start_spacing(step))
    lengths = np.asarray(_check_lengths(lengths), dtype=real)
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
    speed = (length.astype(np.float64) / ((step / fps) * frames)).astype(real)
    return SegmentErrors(first, last, length, t_err, r_err, speed, mode)


def _mean(values: np.ndarray, mode: str) -> float:
    """Plain mean; devkit mode sums sequentially in float32 and divides by a float32 count."""
    if mode == "devkit":
        total = np.cumsum(values, dtype=np.float32)[-1]
        return float(total / np.float32(len(values)))
    return float(np.mean(values))


def pool_segments(*errors: SegmentErrors) -> SegmentErrors:
    """Concatenate the segment errors of several sequences (in the given order), one mode only."""
    modes = {e.mode for e in errors}
    if not errors:
        raise ValueError("nothing to pool: give at least one SegmentErrors")
    if len(modes) != 1:
        raise ValueError(f"cannot pool segment errors of different modes {sorted(modes)}")
    fields = ("first", "last", "length", "t_err", "r_err", "speed")
    return SegmentErrors(*(np.concatenate([getattr(e, f) for e in errors]) for f in fields), mode=modes.pop())


def segment_means(errors: SegmentErrors) -> tuple[float, float]:
    """(mean t_err (m/m), mean r_err (rad/m)) over all segments (at least one), the devkit's stats."""
    return _mean(errors.t_err, errors.mode), _mean(errors.r_err, errors.mode)


def _bins(errors: SegmentErrors, values: np.ndarray, centres: Sequence[float], half_width: float) -> list[Bin]:
    real = values.dtype.type
    rows = []
    for centre in centres:
        mask = np.abs(values - real(centre)) < half_width
        if mask.sum() >= MIN_SEGMENTS:
            t, r = _mean(errors.t_err[mask], errors.mode), _mean(errors.r_err[mask], errors.mode)
            rows.append((float(centre), int(mask.sum()), t, r))
    return rows


def length_bins(errors: SegmentErrors, lengths: Sequence[float] = LENGTHS_M) -> list[Bin]:
    """Devkit per-length rows: segments with ``|len - L| < 1`` m, only bins with >= 3 segments."""
    return _bins(errors, errors.length, lengths, 1.0)


def speed_bins(errors: SegmentErrors) -> list[Bin]:
    """Devkit per-speed rows: segments with ``|v - s| < 2`` m/s, s = 2, 4, ..., 24 (centres in m/s)."""
    return _bins(errors, errors.speed, SPEEDS_MPS, 2.0)


def _bin_row(centre: float, segments: int, t: float, r: float) -> BinErrors:
    return BinErrors(centre, segments, 100.0 * t, RAD_TO_DEG * r)


def summarize(*errors: SegmentErrors, lengths: Sequence[float] = LENGTHS_M) -> KittiErrors:
    """Pool segment errors (in the given order) into the KITTI summary.

    t_err_pct = 100 mean(t_err), r_err_* = mean(r_err) in deg/m and rad/m; per_length rows
    (``length_bins``, centre in m), per_speed rows (``speed_bins``, centre in km/h = 3.6 m/s); rows
    with under 3 segments are left out. No segment at all: the means are None.
    """
    pooled = pool_segments(*errors)
    t_mean, r_mean = segment_means(pooled) if len(pooled) else (None, None)
    return KittiErrors(
        len(pooled), None if t_mean is None else 100.0 * t_mean, None if r_mean is None else RAD_TO_DEG * r_mean,
        r_mean, tuple(_bin_row(length, n, t, r) for length, n, t, r in length_bins(pooled, lengths)),
        tuple(_bin_row(3.6 * speed, n, t, r) for speed, n, t, r in speed_bins(pooled)))


def sequence_mean(entries: Sequence[KittiErrors]) -> SequenceMean:
    """Mean of per-sequence KITTI errors, sequences without segments left out: each the plain float64
    mean of the k per-sequence values (None for k = 0)."""
    scored = [entry for entry in entries if entry.segments]

    def mean(values: list[float]) -> float | None:
        return float(np.mean(values)) if values else None

    return SequenceMean(len(scored), mean([e.t_err_pct for e in scored]), mean([e.r_err_deg_per_m for e in scored]),
                        mean([e.r_err_rad_per_m for e in scored]))


def relative_pose_errors(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose errors of consecutive poses (evo's RPE, delta 1 frame): (N-1,) translation (m), rotation (deg).

    E_k = inv(inv(GT_k) GT_{k+1}) (inv(Est_k) Est_{k+1}); ||t_E|| and the rotation angle of R_E.
    """
    gt, est = _check_pair(gt, est)
    return rpe_errors(gt, est, 1, "frames")


def _aligned_ate(gt: np.ndarray, est: np.ndarray, method: Method) -> np.ndarray:
    """(N,) ATE after a fixed alignment of all poses; empty when the fit is degenerate."""
    try:
        return ate_errors(gt, align_trajectory(gt, est, method)[0])
    except InputError:
        return np.zeros(0)


def frame_errors(
    gt: np.ndarray, est: np.ndarray, consecutive: tuple[np.ndarray, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """Float64 per-frame errors of one sequence behind the report's secondary numbers, keyed by their
    field of ``results.Errors``.

    rpe_t_rmse_m / rpe_r_rmse_deg: relative pose errors of consecutive poses (N-1,) (`consecutive`:
    ``rpe_errors(gt, est, 1, "frames")`` already computed, evo's rotation angles are slow);
    ate_unaligned_rmse_m: position errors (N,) with NO alignment (both trajectories as given);
    ate_se3_rmse_m / ate_sim3_rmse_m: after evo's Umeyama SE(3) / Sim(3) alignment of est onto gt
    ((N,), or (0,) where the fit is degenerate).
    """
    gt, est = _check_pair(gt, est)
    rpe_t, rpe_r = consecutive or rpe_errors(gt, est, 1, "frames")
    return {"rpe_t_rmse_m": rpe_t, "rpe_r_rmse_deg": rpe_r, "ate_unaligned_rmse_m": ate_errors(gt, est),
            "ate_se3_rmse_m": _aligned_ate(gt, est, "se3"), "ate_sim3_rmse_m": _aligned_ate(gt, est, "sim3")}


def _rmse(values: Sequence[np.ndarray]) -> float | None:
    joined = np.concatenate(values)
    return float(np.sqrt(np.mean(joined**2))) if len(joined) else None


def secondary_metrics(*errors: dict[str, np.ndarray]) -> dict[str, float | None]:
    """RMSE of each frame_errors entry over all frames of the given sequences (each aligned alone)."""
    return {key: _rmse([e[key] for e in errors]) for key in errors[0]}


@dataclass(frozen=True)
class _Sequence:
    """One sequence's errors: KITTI segments, ATE (N,), RPE (t, r) at the frame and metre deltas, report errors."""

    segments: SegmentErrors
    ate: np.ndarray
    rpe_frames: tuple[np.ndarray, np.ndarray]
    rpe_metres: tuple[np.ndarray, np.ndarray]
    report: dict[str, np.ndarray]


def _metrics(parts: Sequence[_Sequence], lengths: Sequence[float]) -> Errors:
    """Summary of one or several sequences' errors, pooled (segments, poses and pairs together)."""
    def rpe(key: str) -> RelativeErrors:
        pairs = [getattr(p, key) for p in parts]
        return RelativeErrors(error_statistics(np.concatenate([t for t, _ in pairs])),
                              error_statistics(np.concatenate([r for _, r in pairs])))

    return Errors(**vars(summarize(*(p.segments for p in parts), lengths=lengths)),
                  ate=error_statistics(np.concatenate([p.ate for p in parts])),
                  rpe=Rpe(rpe("rpe_frames"), rpe("rpe_metres")), **secondary_metrics(*(p.report for p in parts)))


def evaluate_detailed(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    mode: Mode = "float64",
    fps: float = 10.0,
    *,
    step: int = 1,
    lengths: Sequence[float] = LENGTHS_M,
    align: Method = "none",
    align_frames: int | None = None,
    align_origin: bool = False,
    rpe_delta_frames: int = 1,
    rpe_delta_m: float = 100.0,
) -> Detailed:
    """Evaluate {name: (gt (N, 3|4, 4), est (N, 3|4, 4))}; returns the Evaluation, aligned poses and segments.

    Sequences are pooled in sorted name order (the devkit's 00..21). Arguments: see
    ``evaluate_sequences``. InputError (naming the sequence) for bad poses, ValueError for bad arguments.
    """
    _check_mode(mode)
    lengths, spacing = _check_lengths(lengths), start_spacing(step)
    if not pairs:
        raise InputError("no sequences to evaluate")
    if not (fps > 0 and rpe_delta_frames >= 1 and rpe_delta_m > 0):
        raise ValueError(f"fps, rpe_delta_frames and rpe_delta_m must be positive, got {fps}, {rpe_delta_frames}, "
                         f"{rpe_delta_m}")
    parts, aligned, entries = {}, {}, {}
    for name in sorted(pairs):
        try:
            gt, est = _check_pair(*pairs[name])
            moved, similarity = align_trajectory(gt, est, align, align_frames, align_origin)
            rpe_frames = rpe_errors(gt, moved, rpe_delta_frames, "frames")
            consecutive = rpe_frames if moved is est and rpe_delta_frames == 1 else None
            parts[name] = _Sequence(
                segment_errors(gt, moved, mode, fps, step=step, lengths=lengths), ate_errors(gt, moved),
                rpe_frames, rpe_errors(gt, moved, rpe_delta_m, "m"), frame_errors(gt, est, consecutive))
        except InputError as error:
            raise InputError(f"sequence {name}: {error}") from None
        aligned[name] = (gt, moved)
        entries[name] = SequenceErrors(**vars(_metrics([parts[name]], lengths)), alignment=similarity,
                                       projected_rotations=projected_rotations(gt) + projected_rotations(moved))
    settings = Settings(mode, fps, step, lengths, spacing, Alignment(align, align_frames, align_origin),
                        rpe_delta_frames, rpe_delta_m)
    result = Evaluation(**vars(_metrics(list(parts.values()), lengths)), settings=settings,
                        sequence_mean=sequence_mean(list(entries.values())), sequences=entries)
    return Detailed(result, aligned, {name: part.segments for name, part in parts.items()})


def evaluate_sequences(pairs: Mapping[str, tuple[np.ndarray, np.ndarray]], mode: Mode = "float64",
                       fps: float = 10.0, **options) -> Evaluation:
    """Evaluate {name: (gt, est)} trajectories (N, 3|4, 4); pooled in sorted name order (the devkit's 00..21).

    `evaluate_detailed`'s result; options are its keywords. mode: float64 | devkit (KITTI metric
    arithmetic); fps: frame rate of the recording; step: the
    sequences keep every step-th frame of it (speeds and segment starts, module docstring); lengths:
    nominal segment lengths (m); align / align_frames / align_origin: alignment of each estimate
    (``trajectory.align_trajectory``), before every metric; rpe_delta_frames / rpe_delta_m: RPE deltas.

    Returns a ``results.Evaluation``: the settings, the errors pooled over all segments, poses and
    pairs (KITTI t/r with per-length and per-speed rows, ATE, RPE, the report's secondary numbers),
    the sequence mean, and each sequence's errors with the similarity it was aligned by. A
    sequence under the shortest length has segments 0 and None means.
    """
    return evaluate_detailed(pairs, mode, fps, **options).result
