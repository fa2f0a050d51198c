"""Figures of the evaluation: KITTI errors vs segment length and vs speed, top-view trajectories.

Figures are built with matplotlib's object API (``Figure``, Agg canvas): no pyplot global state,
no display needed, nothing to close. ``png_bytes`` renders one to PNG.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.evaluation.results import Axis, Evaluation, KittiErrors
from pipeline.experiments import FALLBACK_COLOURS, TRIVIAL_LABELS
from pipeline.geometry import to_homogeneous


def _colour(colours: Mapping[str, str] | None, name: str, index: int) -> str:
    """`name`'s colour in `colours` (`experiments.colours`: one per column), else the index-th fallback."""
    return (colours or {}).get(name) or FALLBACK_COLOURS[index % len(FALLBACK_COLOURS)]


def _figure(width: float, height: float, columns: int = 1) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, np.atleast_1d(fig.subplots(1, columns))


def error_figure(
    evaluations: Mapping[str, KittiErrors],
    axis: Axis,
    title: str = "",
    references: Sequence[str] = TRIVIAL_LABELS,
    colours: Mapping[str, str] | None = None,
) -> Figure:
    """Translation (%) and rotation (deg/m) error vs segment length (m) or speed (km/h).

    evaluations: {method: its errors (an Evaluation, pooled, or one sequence's)}; one curve per method
    from its ``per_length`` or ``per_speed`` rows (methods without rows are left out).
    Methods named in `references` are dashed and do not set the y range (zero motion sits near
    100 % and would flatten every other curve; it runs off the top), unless nothing else is plotted.
    """
    x_label = {"length": "path length [m]", "speed": "speed [km/h]"}[axis]
    fig, (ax_t, ax_r) = _figure(11, 3.6, columns=2)
    curves = {method: rows for method, e in evaluations.items() if (rows := e.rows(axis))}
    scaled = [m for m in curves if m not in references] or list(curves)
    panels = ((ax_t, lambda row: row.t_err_pct, "translation error [%]"),
              (ax_r, lambda row: row.r_err_deg_per_m, "rotation error [deg/m]"))
    for ax, value, y_label in panels:
        for index, (method, rows) in enumerate(curves.items()):
            ax.plot([row.centre for row in rows], [value(row) for row in rows], color=_colour(colours, method, index),
                    marker="o", markersize=4, linestyle="--" if method in references else "-", label=method)
        top = max((value(row) for m in scaled for row in curves[m]), default=0.0)
        ax.set_ylim(0, 1.15 * top if top > 0 else 1.0)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.grid(alpha=0.3)
    if ax_t.lines:
        fig.legend(*ax_t.get_legend_handles_labels(), loc="outside right upper", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def trajectory_figure(gt: np.ndarray, estimates: Mapping[str, np.ndarray], title: str = "",
                      colours: Mapping[str, str] | None = None) -> Figure:
    """Top view (x right, z forward) of ground truth (N, 3|4, 4) and each method's (N, 3|4, 4) poses."""
    fig, (ax,) = _figure(6, 6)
    p_gt = to_homogeneous(gt)[:, :3, 3]
    ax.plot(p_gt[:, 0], p_gt[:, 2], color="black", linewidth=2, label="ground truth")
    for index, (method, poses) in enumerate(estimates.items()):
        p = to_homogeneous(poses)[:, :3, 3]
        ax.plot(p[:, 0], p[:, 2], color=_colour(colours, method, index), linewidth=1.2, label=method)
    ax.plot(p_gt[0, 0], p_gt[0, 2], "ks", markersize=7, fillstyle="none", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title)
    return fig


def loss_figure(histories: Mapping[str, Sequence[Mapping]], title: str = "",
                colours: Mapping[str, str] | None = None) -> Figure:
    """Pose loss per epoch of each run ('LS-VO (BF) s0' -> log rows with epoch, train_pose[, val_pose]):
    training solid, validation dashed, log scale, to show whether the validation loss has flattened."""
    fig, (ax,) = _figure(7, 4)
    for index, (label, rows) in enumerate(histories.items()):
        epochs = [row["epoch"] for row in rows]
        colour_ = _colour(colours, label, index)
        ax.plot(epochs, [row["train_pose"] for row in rows], color=colour_, linewidth=1.2, label=f"{label} train")
        if rows and "val_pose" in rows[0]:
            ax.plot(epochs, [row["val_pose"] for row in rows], color=colour_, linewidth=1.2, linestyle="--",
                    label=f"{label} validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("pose loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    if title:
        ax.set_title(title)
    return fig


def png_bytes(fig: Figure, dpi: int = 100) -> bytes:
    """Render a figure to PNG bytes (no Software metadata, so equal figures give equal bytes)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, metadata={"Software": None})
    return buffer.getvalue()


def odometry_figures(
    evaluations: Mapping[str, Evaluation], trajectories: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]]
) -> dict[str, Figure]:
    """The figures of `lsvo evaluate odometry`, several methods overlaid: {file name: Figure}.

    evaluations: {method: Evaluation}; trajectories: {method: {sequence: (gt (N, 4, 4), the
    estimate as evaluated (N, 4, 4))}}, the same sequences and ground truth for every method.
    Files: ``trajectory_NN.png``, ``error_vs_length_NN.png``, ``error_vs_speed_NN.png`` per
    sequence, and ``error_vs_length.png``, ``error_vs_speed.png`` pooled over all sequences; every
    title names the alignment of the first evaluation.
    """
    first = next(iter(trajectories.values()))
    align = next(iter(evaluations.values())).settings.align.method
    tag = f"alignment {align}"
    figures = {f"error_vs_{axis}.png": error_figure(evaluations, axis, title=f"all sequences, pooled ({tag})")
               for axis in ("length", "speed")}
    for name, (gt, _) in first.items():
        figures[f"trajectory_{name}.png"] = trajectory_figure(
            gt, {method: runs[name][1] for method, runs in trajectories.items()}, title=f"{name} ({tag})")
        for axis in ("length", "speed"):
            figures[f"error_vs_{axis}_{name}.png"] = error_figure(
                {method: e.sequences[name] for method, e in evaluations.items()}, axis, title=f"{name} ({tag})")
    return figures
