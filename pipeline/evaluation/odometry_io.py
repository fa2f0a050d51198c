"""Files and tables of the odometry evaluation: pose files in, evaluation JSON and terminal tables out.

Pose files are KITTI (12 numbers a line: the row-major 3x4 camera-to-world ``[R | t]``; read by
``pipeline.datasets.kitti.read_poses``) or TUM (8 numbers a line: ``timestamp x y z qx qy qz qw``,
``#`` comments; read by evo's ``file_interface.read_tum_trajectory_file``), told apart by the count
of numbers on the first line. Ground truth and estimate are matched pose by pose (the KITTI
metric needs consecutive frames), so they must have the same count; when both are TUM files their
timestamps must also agree to ``TIME_TOLERANCE_S``.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.evaluation.trajectory import first_non_rigid
from pipeline.io import atomic_path

TIME_TOLERANCE_S = 1e-3
TUM_COLUMNS = 8


def _first_row(path: Path) -> list[str]:
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            return line.split()
    return []


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """KITTI or TUM pose file -> ((N, 4, 4) float64 camera-to-world poses, (N,) timestamps or None for KITTI).

    InputError naming the file for a missing, empty or malformed file or non-finite values.
    """
    path = Path(path)
    if not path.is_file() or len(_first_row(path)) != TUM_COLUMNS:
        return read_poses(path), None
    from evo.tools.file_interface import FileInterfaceException, read_tum_trajectory_file

    try:
        trajectory = read_tum_trajectory_file(path)
    except FileInterfaceException as error:
        raise InputError(f"{path}: {error}") from None
    poses, times = np.asarray(trajectory.poses_se3, dtype=np.float64), np.asarray(trajectory.timestamps)
    finite = np.isfinite(poses).all(axis=(1, 2)) & np.isfinite(times)
    if not finite.all():
        raise InputError(f"{path}: pose {np.argmin(finite)} is not finite")
    return poses, times


def expand_runs(patterns: Sequence[str]) -> list[Path]:
    """Estimate arguments -> paths: each a path, or a glob (``*?[``) expanded in sorted order; duplicates dropped.

    InputError for a glob that matches nothing.
    """
    paths: list[Path] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            matches = sorted(glob.glob(pattern))
            if not matches:
                raise InputError(f"--est {pattern}: no file or folder matches")
            paths += [Path(match) for match in matches]
        else:
            paths.append(Path(pattern))
    return list(dict.fromkeys(paths))


def run_labels(paths: Sequence[Path]) -> list[str]:
    """A short unique label per run: the file stem (folder name), with as many parent folders as it takes.

    e.g. [runs/a/00.txt, runs/b/00.txt] -> ["a/00", "b/00"]; [x/orb.txt] -> ["orb"].
    """
    for depth in range(1, max(len(Path(p).parts) for p in paths) + 1):
        labels = ["/".join([*Path(p).parts[-depth:-1], Path(p).stem]) for p in paths]
        if len(set(labels)) == len(labels):
            return labels
    return [str(p) for p in paths]


def pair_files(gt: Path, est: Path) -> dict[str, tuple[Path, Path]]:
    """{sequence name: (gt file, est file)}: two pose files (named by gt's stem), or two folders of NN.txt.

    Folders are matched by file name; any estimate without ground truth, or no match at all, is an
    InputError listing the names. Ground truth without an estimate is ignored (as the devkit does).
    """
    gt, est = Path(gt), Path(est)
    for path in (gt, est):
        if not path.exists():
            raise InputError(f"{path}: no such file or folder")
    if gt.is_dir() != est.is_dir():
        raise InputError(f"{gt} and {est}: give two pose files or two folders of NN.txt, not one of each")
    if not gt.is_dir():
        return {gt.stem: (gt, est)}
    gt_files = {p.stem: p for p in sorted(gt.glob("*.txt"))}
    est_files = {p.stem: p for p in sorted(est.glob("*.txt"))}
    unmatched = sorted(set(est_files) - set(gt_files))
    if unmatched or not est_files:
        raise InputError(
            f"{est}: estimates without ground truth in {gt}: {', '.join(unmatched) or 'no NN.txt files at all'}"
        )
    return {name: (gt_files[name], est_files[name]) for name in est_files}


def _check_rigid(path: Path, poses: np.ndarray) -> None:
    bad = first_non_rigid(poses)
    if bad is not None:
        rot = poses[bad, :3, :3]
        deviation = np.abs(rot.T @ rot - np.eye(3)).max()
        raise InputError(f"{path}: pose {bad} has a non-rigid rotation "
                         f"(max |R^T R - I| = {deviation:.2g}, det R = {np.linalg.det(rot):.6g})")


def load_pairs(gt: Path, est: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read (gt, est) pose pairs of ``pair_files(gt, est)``: {name: ((N, 4, 4), (N, 4, 4))}.

    InputError naming the file for: a pose-count mismatch (both files and both counts), a
    non-rigid rotation, TUM timestamps that disagree, or any reading problem (``read_trajectory``).
    """
    pairs = {}
    for name, (gt_file, est_file) in pair_files(gt, est).items():
        (gt_poses, gt_times), (est_poses, est_times) = read_trajectory(gt_file), read_trajectory(est_file)
        if len(gt_poses) != len(est_poses):
            raise InputError(f"{est_file}: {len(est_poses)} poses, but {gt_file} has {len(gt_poses)}")
        _check_rigid(gt_file, gt_poses)
        _check_rigid(est_file, est_poses)
        if gt_times is not None and est_times is not None:
            off = np.abs(gt_times - est_times) > TIME_TOLERANCE_S
            if off.any():
                k = int(np.argmax(off))
                raise InputError(f"{est_file}: pose {k} has timestamp {est_times[k]:.6f} s, "
                                 f"but {gt_file} has {gt_times[k]:.6f} s (poses are matched by index)")
        pairs[name] = (gt_poses, est_poses)
    return pairs


def write_evaluation(path: Path, evaluation: dict) -> None:
    """Write an evaluation dict as JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(evaluation, indent=2) + "\n")


@dataclass(frozen=True)
class EvaluationFailure:
    """What the evaluation of a method that wrote no trajectory holds (the geometric VO lost track on
    some test group): why, per group. The tables show it as "fail", as the paper's do."""

    reason: str


def write_failure(path: Path, failure: EvaluationFailure) -> None:
    """Write a failure record, {"failed": true, "reason": ...}, in place of an evaluation, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"failed": True, "reason": failure.reason}, indent=1) + "\n")


def read_outcome(path: Path) -> dict | EvaluationFailure:
    """An evaluation (as `read_evaluation`) or the failure record written in its place."""
    record = _read_json(path)
    if isinstance(record, dict) and record.get("failed") is True:
        return EvaluationFailure(str(record.get("reason", "")))
    return _checked_evaluation(path, record)


def read_evaluation(path: Path) -> dict:
    """Read an evaluation JSON written by write_evaluation; InputError if missing or malformed."""
    return _checked_evaluation(path, _read_json(path))


def _read_json(path: Path) -> object:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: evaluation file not found") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None


def _checked_evaluation(path: Path, evaluation: object) -> dict:
    if not isinstance(evaluation, dict) or "t_err_pct" not in evaluation or "sequences" not in evaluation:
        raise InputError(f"{path}: not a KITTI evaluation (no t_err_pct/sequences)")
    return evaluation


def describe_alignment(align: Mapping | None) -> str:
    """The "align" record of an evaluation in words, e.g. "alignment sim3 (first 100 poses) + origin"."""
    align = align or {"method": "none"}
    text = f"alignment {align['method']}"
    if align.get("frames"):
        text += f" (first {align['frames']} poses)"
    return text + (" + origin" if align.get("origin") else "")


def describe_settings(settings: Mapping) -> str:
    """One line of an evaluation's settings: alignment, mode, rate, step, start spacing, lengths."""
    lengths = settings.get("lengths_m") or []
    span = f"{lengths[0]:g}..{lengths[-1]:g} m" if len(lengths) > 1 else f"{lengths[0]:g} m" if lengths else "?"
    spacing = settings.get("segment_start_every", 10)
    return (f"{describe_alignment(settings.get('align'))}; mode {settings['mode']}; {settings.get('fps', 10.0):g} Hz, "
            f"step {settings.get('step', 1)} (a segment starts every {spacing} frames); lengths {span}")


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _get(entry: Mapping, *path: str) -> float | None:
    """entry[path[0]][path[1]]...; None where a level is missing."""
    for key in path:
        entry = (entry or {}).get(key)
    return entry


def format_table(evaluation: dict) -> str:
    """Terminal table of an evaluation: settings, one row per sequence, the pooled and sequence-mean rows, a legend."""
    rpe_f, rpe_m = evaluation.get("rpe_delta_frames", 1), evaluation.get("rpe_delta_m", 100.0)
    columns = (("t_err [%]", 11), ("r_err [deg/m]", 15), ("ATE [m]", 9), (f"RPE {rpe_f}f t [m]", 14),
               (f"RPE {rpe_f}f r [deg]", 16), (f"RPE {rpe_m:g}m t [m]", 16), (f"RPE {rpe_m:g}m r [deg]", 18))
    header = f"{'sequence':<10}{'segments':>9}" + "".join(f"{name:>{width}}" for name, width in columns)
    rule = "-" * len(header)

    def row(name: str, entry: Mapping) -> str:
        values = ((entry.get("t_err_pct"), 4), (entry.get("r_err_deg_per_m"), 6), (_get(entry, "ate", "rmse"), 3),
                  (_get(entry, "rpe", "frames", "t", "rmse"), 4), (_get(entry, "rpe", "frames", "r", "rmse"), 4),
                  (_get(entry, "rpe", "metres", "t", "rmse"), 4), (_get(entry, "rpe", "metres", "r", "rmse"), 4))
        return f"{name:<10}{entry['segments']:>9d}" + "".join(
            f"{_cell(value, digits):>{width}}" for (value, digits), (_, width) in zip(values, columns))

    mean = evaluation.get("sequence_mean")
    rows = [f"KITTI odometry: {describe_settings(evaluation)}", header, rule,
            *(row(name, entry) for name, entry in evaluation["sequences"].items()), rule, row("pooled", evaluation)]
    if mean is not None:
        rows.append(row("seq-mean", {**mean, "segments": mean["sequences"]}))
    rows.append("pooled: all segments, poses and pairs of all sequences together (the devkit's average); seq-mean: "
                "mean of the per-sequence t/r (its segments column counts sequences); ATE and RPE: RMSE (evo); "
                f"every number after {describe_alignment(evaluation.get('align'))}")
    return "\n".join(rows)


def _spread(stat: Mapping | None, digits: int) -> str:
    if not stat or stat["mean"] is None:
        return "-"
    mean = f"{stat['mean']:.{digits}f}"
    return mean if stat["std"] is None else f"{mean} ± {stat['std']:.{digits}f}"


def format_aggregate(aggregate: dict) -> str:
    """Terminal table of ``aggregate_runs``: mean ± std of t, r and ATE per sequence, pooled and sequence mean."""
    columns = (("t_err_pct", "t_err [%]", 4, 20), ("r_err_deg_per_m", "r_err [deg/m]", 6, 22),
               ("ate.rmse", "ATE [m]", 3, 18))
    header = f"{'sequence':<10}" + "".join(f"{label:>{width}}" for _, label, _, width in columns)

    def row(name: str, metrics: Mapping, prefix: str = "") -> str:
        return f"{name:<10}" + "".join(f"{_spread(metrics.get(prefix + key), digits):>{width}}"
                                       for key, _, digits, width in columns)

    std = f"sample std, ddof {aggregate['ddof']}" if aggregate["runs"] > 1 else "one run: no std"
    rows = [f"mean ± std over {aggregate['runs']} runs ({std}); {describe_settings(aggregate['settings'])}",
            header, "-" * len(header), *(row(name, m) for name, m in aggregate["sequences"].items()),
            "-" * len(header), row("pooled", aggregate["metrics"]),
            row("seq-mean", aggregate["metrics"], "sequence_mean.")]
    return "\n".join(rows)
