"""The output files of the official KITTI devkit (``evaluate_odometry.cpp``), from our segment errors.

Written under one folder, as the devkit writes them under its result folder (every number with C's
``%f``, six decimals; t in m/m, r in rad/m, lengths in m, speeds in m/s, as the devkit stores them):

* ``errors/NN.txt`` (``saveSequenceErrors``): one row a segment, in the devkit's order,
  ``first_frame r_err t_err len speed`` (``"%d %f %f %f %f"``); first_frame indexes the poses given.
* ``plot_path/NN.txt`` (``savePathPlot``): every 3rd pose, ``x_gt z_gt x_est z_est`` (``"%f %f %f %f"``),
  the estimate as evaluated (after alignment).
* ``plot_error/NN_tl.txt``, ``NN_rl.txt`` (``saveErrorPlots``): ``length mean`` rows of t and r per
  segment length; ``NN_ts.txt``, ``NN_rs.txt``: ``speed mean`` rows per speed bin (2, 4, ..., 24 m/s);
  only bins with at least 3 segments (``"%f %f"``). ``avg_*.txt``: the same over all sequences pooled.
* ``stats.txt`` (``saveStats``): ``t_err r_err``, the means over all segments pooled (``"%f %f"``).

The devkit writes ``plot_error`` and ``plot_path`` only for sequences 00-15 and draws them with
gnuplot; here every sequence gets its files and no gnuplot scripts. In devkit mode the numbers are
the devkit's float32 values, so the files match the devkit's to the last digit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pipeline.evaluation.kitti_metric import (
    LENGTHS_M,
    SegmentErrors,
    length_bins,
    pool_segments,
    segment_means,
    speed_bins,
)
from pipeline.io import atomic_path

PATH_STEP = 3


def sequence_errors_text(errors: SegmentErrors) -> str:
    """errors/NN.txt: ``first_frame r_err t_err len speed`` a segment."""
    return "".join(f"{first:d} {r:f} {t:f} {length:f} {speed:f}\n" for first, r, t, length, speed in zip(
        errors.first.tolist(), errors.r_err.tolist(), errors.t_err.tolist(), errors.length.tolist(),
        errors.speed.tolist()))


def path_text(gt: np.ndarray, est: np.ndarray) -> str:
    """plot_path/NN.txt: ``x_gt z_gt x_est z_est`` of every 3rd pose of gt, est (N, 4, 4)."""
    rows = np.stack([gt[::PATH_STEP, 0, 3], gt[::PATH_STEP, 2, 3], est[::PATH_STEP, 0, 3], est[::PATH_STEP, 2, 3]], 1)
    return "".join(f"{a:f} {b:f} {c:f} {d:f}\n" for a, b, c, d in rows.tolist())


def error_plot_texts(errors: SegmentErrors, prefix: str, lengths: Sequence[float] = LENGTHS_M) -> dict[str, str]:
    """plot_error/<prefix>_tl|rl|ts|rs.txt: ``length|speed mean`` rows of bins with >= 3 segments."""
    by_length, by_speed = length_bins(errors, lengths), speed_bins(errors)
    return {
        f"{prefix}_tl.txt": "".join(f"{centre:f} {t:f}\n" for centre, _, t, _ in by_length),
        f"{prefix}_rl.txt": "".join(f"{centre:f} {r:f}\n" for centre, _, _, r in by_length),
        f"{prefix}_ts.txt": "".join(f"{centre:f} {t:f}\n" for centre, _, t, _ in by_speed),
        f"{prefix}_rs.txt": "".join(f"{centre:f} {r:f}\n" for centre, _, _, r in by_speed),
    }


def stats_text(errors: SegmentErrors) -> str:
    """stats.txt: ``t_err r_err``, mean over all segments (at least one)."""
    t, r = segment_means(errors)
    return f"{t:f} {r:f}\n"


def devkit_files(
    segments: Mapping[str, SegmentErrors],
    trajectories: Mapping[str, tuple[np.ndarray, np.ndarray]],
    lengths: Sequence[float] = LENGTHS_M,
) -> dict[str, str]:
    """{relative path: text} of the devkit's outputs for {name: SegmentErrors} and {name: (gt, est)}.

    Sequences in sorted order (the devkit's); no stats.txt and no avg_* files without any segment
    (the devkit skips them too).
    """
    names = sorted(segments)
    files: dict[str, str] = {}
    for name in names:
        files[f"errors/{name}.txt"] = sequence_errors_text(segments[name])
        files[f"plot_path/{name}.txt"] = path_text(*trajectories[name])
        files |= error_plot_texts(segments[name], f"plot_error/{name}", lengths)
    pooled = pool_segments(*(segments[name] for name in names))
    if len(pooled):
        files |= error_plot_texts(pooled, "plot_error/avg", lengths)
        files["stats.txt"] = stats_text(pooled)
    return files


def write_devkit_files(folder: Path, files: Mapping[str, str]) -> None:
    """Write {relative path: text} under folder, replacing the folder as a whole (atomically)."""
    with atomic_path(folder) as tmp:
        for name, text in files.items():
            (tmp / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp / name).write_text(text)
