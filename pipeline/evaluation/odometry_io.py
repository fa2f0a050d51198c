"""Files and tables of the odometry evaluation: pose files in; evaluation JSON (the one writer and reader of
the ``results`` records: `evaluation_json` tells the format) and terminal tables out.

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
from dataclasses import fields, is_dataclass
from functools import cache
from itertools import zip_longest
from pathlib import Path
from types import UnionType
from typing import get_args, get_origin, get_type_hints

import numpy as np

from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.evaluation.results import (
    CENTRES,
    Aggregate,
    Alignment,
    Errors,
    Evaluation,
    EvaluationFailure,
    Settings,
    Spread,
)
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


POOLED = "pooled: mean over all segments of all sequences (the devkit's average)"
SEQUENCE_MEAN = "mean over sequences of each sequence's pooled error (sequences without segments left out)"
ROW_CENTRES = {"per_length": CENTRES["length"], "per_speed": CENTRES["speed"]}  # a row's centre, by its list


def write_evaluation(path: Path, evaluation: Evaluation) -> None:
    """Write an evaluation as JSON (`evaluation_json`), atomically."""
    _write_json(path, evaluation_json(evaluation), indent=2)


def write_runs(path: Path, evaluations: Mapping[str, Evaluation], aggregate: Aggregate) -> None:
    """Write several runs' evaluations and their aggregate as JSON, atomically:
    {"runs": {label: evaluation_json}, "aggregate": {"runs", "ddof", "settings", "metrics", "sequences"}}."""
    _write_json(path, {"runs": {label: evaluation_json(e) for label, e in evaluations.items()},
                       "aggregate": _to_json(aggregate)}, indent=2)


def write_failure(path: Path, failure: EvaluationFailure) -> None:
    """Write a failure record, {"failed": true, "reason": ...}, in place of an evaluation, atomically."""
    _write_json(path, {"failed": True, "reason": failure.reason}, indent=1)


def read_outcome(path: Path) -> Evaluation | EvaluationFailure:
    """An evaluation (as `read_evaluation`) or the failure record written in its place."""
    record = _read_json(path)
    if isinstance(record, dict) and record.get("failed") is True:
        return EvaluationFailure(str(record.get("reason", "")))
    return _checked_evaluation(path, record)


def read_evaluation(path: Path) -> Evaluation:
    """Read an evaluation JSON written by write_evaluation; InputError if missing or malformed."""
    return _checked_evaluation(path, _read_json(path))


def evaluation_json(evaluation: Evaluation) -> dict:
    """An Evaluation's JSON form: the records' field names as keys, in field order (tuples as lists, a
    similarity's arrays as nested lists), except that the settings come first, flat, each average is
    labelled ("average": POOLED or SEQUENCE_MEAN), and a per-length or per-speed row names its centre
    by ROW_CENTRES."""
    body = _to_json(evaluation)
    settings = body.pop("settings")
    body["sequence_mean"] = {"average": SEQUENCE_MEAN, **body["sequence_mean"]}
    return {**settings, "average": POOLED, **body}


def _to_json(value: object, name: str = "") -> object:
    """JSON form of a record (see `evaluation_json`) or of one of its values, `name` the field holding it."""
    if is_dataclass(value):
        return {field: _to_json(item, field) for field, item in vars(value).items()}
    if isinstance(value, tuple):
        items = [_to_json(item) for item in value]
        return [_renamed(item, "centre", ROW_CENTRES[name]) for item in items] if name in ROW_CENTRES else items
    if isinstance(value, Mapping):
        return {key: _to_json(item) for key, item in value.items()}
    return value.tolist() if isinstance(value, np.ndarray) else value


def _from_json(kind: object, value: object, name: str = "") -> object:
    """The inverse of `_to_json`: a value of type `kind` (a record, tuple, mapping, array or scalar)."""
    if value is None:
        return None
    if is_dataclass(kind):
        hints = _hints(kind)
        return kind(**{f.name: _from_json(hints[f.name], value[f.name], f.name) for f in fields(kind)})
    origin, args = get_origin(kind), get_args(kind)
    if origin is tuple:
        items = [_renamed(item, ROW_CENTRES[name], "centre") for item in value] if name in ROW_CENTRES else value
        return tuple(_from_json(args[0], item) for item in items)
    if origin is Mapping:
        return {key: _from_json(args[1], item) for key, item in value.items()}
    if origin is UnionType:
        return _from_json(next(arg for arg in args if arg is not type(None)), value)
    return np.array(value) if kind is np.ndarray else value


@cache
def _hints(kind: type) -> dict[str, object]:
    return get_type_hints(kind)


def _renamed(entry: dict, old: str, new: str) -> dict:
    return {new if key == old else key: value for key, value in entry.items()}


def _write_json(path: Path, record: object, indent: int) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(record, indent=indent) + "\n")


def _read_json(path: Path) -> object:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: evaluation file not found") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None


def _checked_evaluation(path: Path, record: object) -> Evaluation:
    """The Evaluation of an evaluation JSON (the settings read from its top level)."""
    try:
        return _from_json(Evaluation, {**record, "settings": record})
    except (KeyError, TypeError, AttributeError, ValueError) as error:
        raise InputError(f"{path}: not a KITTI evaluation (missing or malformed {error})") from None


def describe_alignment(align: Alignment) -> str:
    """The alignment asked for in words, e.g. "alignment sim3 (first 100 poses) + origin"."""
    text = f"alignment {align.method}"
    if align.frames:
        text += f" (first {align.frames} poses)"
    return text + (" + origin" if align.origin else "")


def describe_settings(settings: Settings) -> str:
    """One line of an evaluation's settings: alignment, mode, rate, step, start spacing, lengths."""
    lengths = settings.lengths_m
    span = f"{lengths[0]:g}..{lengths[-1]:g} m" if len(lengths) > 1 else f"{lengths[0]:g} m"
    return (f"{describe_alignment(settings.align)}; mode {settings.mode}; {settings.fps:g} Hz, step {settings.step} "
            f"(a segment starts every {settings.segment_start_every} frames); lengths {span}")


def _cell(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _numbers(errors: Errors) -> tuple[float | None, ...]:
    """The numbers of a table row: t, r, ATE and the RPE at both deltas, RMSE."""
    rpe = errors.rpe
    return (errors.t_err_pct, errors.r_err_deg_per_m, errors.ate.rmse, rpe.frames.t.rmse, rpe.frames.r.rmse,
            rpe.metres.t.rmse, rpe.metres.r.rmse)


def format_table(evaluation: Evaluation) -> str:
    """Terminal table of an evaluation: settings, one row per sequence, the pooled and sequence-mean rows, a legend."""
    settings = evaluation.settings
    rpe_f, rpe_m = settings.rpe_delta_frames, settings.rpe_delta_m
    columns = (("t_err [%]", 11, 4), ("r_err [deg/m]", 15, 6), ("ATE [m]", 9, 3), (f"RPE {rpe_f}f t [m]", 14, 4),
               (f"RPE {rpe_f}f r [deg]", 16, 4), (f"RPE {rpe_m:g}m t [m]", 16, 4), (f"RPE {rpe_m:g}m r [deg]", 18, 4))
    header = f"{'sequence':<10}{'segments':>9}" + "".join(f"{name:>{width}}" for name, width, _ in columns)
    rule = "-" * len(header)

    def row(name: str, count: int, values: Sequence[float | None]) -> str:
        """The row's values in the columns, "-" for None and past the last value."""
        return f"{name:<10}{count:>9d}" + "".join(
            f"{_cell(value, digits):>{width}}" for value, (_, width, digits) in zip_longest(values, columns))

    mean = evaluation.sequence_mean
    rows = [f"KITTI odometry: {describe_settings(settings)}", header, rule,
            *(row(name, entry.segments, _numbers(entry)) for name, entry in evaluation.sequences.items()), rule,
            row("pooled", evaluation.segments, _numbers(evaluation)),
            row("seq-mean", mean.sequences, (mean.t_err_pct, mean.r_err_deg_per_m)),
            "pooled: all segments, poses and pairs of all sequences together (the devkit's average); seq-mean: "
            "mean of the per-sequence t/r (its segments column counts sequences); ATE and RPE: RMSE (evo); "
            f"every number after {describe_alignment(settings.align)}"]
    return "\n".join(rows)


def _spread(stat: Spread | None, digits: int) -> str:
    if stat is None or stat.mean is None:
        return "-"
    mean = f"{stat.mean:.{digits}f}"
    return mean if stat.std is None else f"{mean} ± {stat.std:.{digits}f}"


def format_aggregate(aggregate: Aggregate) -> str:
    """Terminal table of ``aggregate_runs``: mean ± std of t, r and ATE per sequence, pooled and sequence mean."""
    columns = (("t_err_pct", "t_err [%]", 4, 20), ("r_err_deg_per_m", "r_err [deg/m]", 6, 22),
               ("ate.rmse", "ATE [m]", 3, 18))
    header = f"{'sequence':<10}" + "".join(f"{label:>{width}}" for _, label, _, width in columns)

    def row(name: str, metrics: Mapping[str, Spread], prefix: str = "") -> str:
        return f"{name:<10}" + "".join(f"{_spread(metrics.get(prefix + path), digits):>{width}}"
                                       for path, _, digits, width in columns)

    std = f"sample std, ddof {aggregate.ddof}" if aggregate.runs > 1 else "one run: no std"
    rows = [f"mean ± std over {aggregate.runs} runs ({std}); {describe_settings(aggregate.settings)}",
            header, "-" * len(header), *(row(name, m) for name, m in aggregate.sequences.items()),
            "-" * len(header), row("pooled", aggregate.metrics),
            row("seq-mean", aggregate.metrics, "sequence_mean.")]
    return "\n".join(rows)
