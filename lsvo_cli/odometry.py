"""`lsvo evaluate odometry`: the KITTI odometry metric, ATE and RPE of any trajectories, as VO evaluators give them."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from lsvo_cli.base import command, evaluate_app
from pipeline.errors import InputError


def parse_lengths(text: str | None) -> tuple[float, ...] | None:
    """"10,20,40" -> (10.0, 20.0, 40.0); None stays None (the devkit's 100..800 m). InputError unless positive."""
    if text is None:
        return None
    try:
        lengths = tuple(float(part) for part in text.split(","))
    except ValueError:
        lengths = ()
    if not lengths or not all(0 < length < float("inf") for length in lengths):
        raise InputError(f"--lengths {text}: give positive metres separated by commas, e.g. 10,20,40")
    return lengths


def check_options(mode: str, align: str, align_frames: int | None, align_origin: bool, fps: float, step: int,
                  rpe_frames: int, rpe_metres: float) -> None:
    """InputError naming the option for any bad option value or combination."""
    from pipeline.evaluation.kitti_metric import MODES
    from pipeline.evaluation.trajectory import ALIGNMENTS

    if mode not in MODES:
        raise InputError(f"--mode {mode}: choose {' or '.join(MODES)}")
    if align not in ALIGNMENTS:
        raise InputError(f"--align {align}: choose {', '.join(ALIGNMENTS[:-1])} or {ALIGNMENTS[-1]}")
    if align_origin and align in ("se3", "sim3"):
        raise InputError(f"--align-origin cannot follow --align {align} (evo refuses it too): use none or scale")
    if align_frames is not None and align == "none":
        raise InputError("--align-frames needs --align scale, se3 or sim3")
    if align_frames is not None and align_frames < 1:
        raise InputError(f"--align-frames {align_frames}: must be at least 1")
    if not fps > 0:
        raise InputError(f"--fps {fps:g}: must be positive")
    if step < 1:
        raise InputError(f"--step {step}: must be at least 1 (the sequences keep every step-th frame)")
    if rpe_frames < 1:
        raise InputError(f"--rpe-frames {rpe_frames}: must be at least 1")
    if not rpe_metres > 0:
        raise InputError(f"--rpe-metres {rpe_metres:g}: must be positive")


@command(evaluate_app, "odometry")
def evaluate_odometry(
    gt: Path = typer.Option(..., help="Ground truth: a KITTI (or TUM) pose file or a folder of NN.txt."),
    est: list[str] = typer.Option(..., help="Estimate: a pose file or a folder of NN.txt. Repeat it, or give a "
                                  "quoted glob, to score several runs and add their mean ± std."),
    mode: str = typer.Option("float64", help="float64 | devkit (the devkit's float32 arithmetic, its exact digits)."),
    align: str = typer.Option("none", help="Alignment of each estimate before every metric: none (metric-scale "
                              "methods) | scale | se3 | sim3 (evo's Umeyama; scale = Sim(3) scale alone)."),
    align_frames: Optional[int] = typer.Option(None, help="Fit the alignment on the first N poses (default: all)."),
    align_origin: bool = typer.Option(False, "--align-origin", help="Then move the first pose onto the ground "
                                      "truth's (evo --align_origin; with --align none or scale)."),
    fps: float = typer.Option(10.0, help="Frame rate of the recording (KITTI 10, Malaga 20): speeds."),
    step: int = typer.Option(1, help="The sequences keep every step-th frame (d2: 2): speeds, and a segment "
                             "starts every round(10/step) frames (1 s at 10 Hz, as the devkit)."),
    lengths: Optional[str] = typer.Option(None, help="Segment lengths in metres, e.g. 10,20,40 for short "
                                          "sequences (default: the devkit's 100,200,...,800)."),
    rpe_frames: int = typer.Option(1, help="RPE frame delta."),
    rpe_metres: float = typer.Option(100.0, help="RPE delta in metres of ground-truth path."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the full result as JSON (several runs: "
                                            "{runs: {label: result}, aggregate: ...})."),
    plots: Optional[Path] = typer.Option(None, help="Folder for path, error-vs-length and error-vs-speed plots, "
                                         "per sequence and pooled, the runs overlaid."),
    devkit_out: Optional[Path] = typer.Option(None, help="Folder for the devkit's files: stats.txt, errors/NN.txt, "
                                              "plot_error/NN_{tl,rl,ts,rs}.txt, plot_path/NN.txt "
                                              "(a subfolder per run)."),
) -> None:
    """KITTI odometry metric (translational % and rotational deg/m over 100..800 m segments), ATE and RPE.

    Prints one table per run (and mean ± std over runs); the alignment, mode, rate and lengths are
    printed with the numbers and recorded in the JSON.
    """
    from pipeline.evaluation import kitti_metric, odometry_io
    from pipeline.evaluation.aggregate import aggregate_runs

    check_options(mode, align, align_frames, align_origin, fps, step, rpe_frames, rpe_metres)
    segment_lengths = parse_lengths(lengths) or kitti_metric.LENGTHS_M
    runs = odometry_io.expand_runs(est)
    labels = odometry_io.run_labels(runs)
    details = {}
    for label, path in zip(labels, runs):
        pairs = odometry_io.load_pairs(gt, path)
        if align_frames is not None:
            for name, (_, est_file) in odometry_io.pair_files(gt, path).items():
                if align_frames > (poses := len(pairs[name][1])):
                    raise InputError(f"{est_file}: --align-frames {align_frames} but it has {poses} poses")
        details[label] = kitti_metric.evaluate_detailed(
            pairs, mode=mode, fps=fps, step=step, lengths=segment_lengths, align=align, align_frames=align_frames,
            align_origin=align_origin, rpe_delta_frames=rpe_frames, rpe_delta_m=rpe_metres)
    results = {label: detail.result for label, detail in details.items()}
    for label, result in results.items():
        typer.echo((f"\nrun {label}\n" if len(runs) > 1 else "") + odometry_io.format_table(result))
    aggregate = aggregate_runs(list(results.values())) if len(runs) > 1 else None
    if aggregate:
        typer.echo("\n" + odometry_io.format_aggregate(aggregate))
    if json_out and aggregate:
        odometry_io.write_runs(json_out, results, aggregate)
    elif json_out:
        odometry_io.write_evaluation(json_out, results[labels[0]])
    if devkit_out:
        from pipeline.evaluation.devkit_files import devkit_files, write_devkit_files

        for label, detail in details.items():
            folder = devkit_out / label.replace("/", "_") if len(runs) > 1 else devkit_out
            write_devkit_files(folder, devkit_files(detail.segments, detail.aligned, segment_lengths))
        typer.echo(f"devkit files: {devkit_out}")
    if plots:
        from pipeline.evaluation.plots import odometry_figures, png_bytes
        from pipeline.io import atomic_path

        figures = odometry_figures(results, {label: detail.aligned for label, detail in details.items()})
        for name, figure in figures.items():
            with atomic_path(plots / name) as tmp:
                tmp.write_bytes(png_bytes(figure))
        typer.echo(f"plots: {plots}")
