"""`lsvo evaluate odometry`: the KITTI odometry metric of any trajectories, for users of the field's evaluators."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from lsvo_cli.base import command, evaluate_app


@command(evaluate_app, "odometry")
def evaluate_odometry(
    gt: Path = typer.Option(..., help="Ground truth: a KITTI pose file or a folder of NN.txt."),
    est: Path = typer.Option(..., help="Estimate: a KITTI pose file or a folder of NN.txt."),
    mode: str = typer.Option("float64", help="float64 | devkit (the devkit's float32 arithmetic)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the full result as JSON."),
    plots: Optional[Path] = typer.Option(None, help="Folder for error-vs-length/speed and trajectory plots."),
    fps: float = typer.Option(10.0, help="Frame rate for the speed figures only (Malaga: 20)."),
) -> None:
    """KITTI odometry metric (translational % and rotational deg/m over 100..800 m segments)."""
    from pipeline.evaluation import kitti_metric

    pairs = kitti_metric.load_pairs(gt, est)
    result = kitti_metric.evaluate_sequences(pairs, mode=mode, fps=fps)
    typer.echo(kitti_metric.format_table(result))
    if json_out:
        kitti_metric.write_evaluation(json_out, result)
    if plots:
        from pipeline.evaluation.plots import error_figure, png_bytes, trajectory_figure
        from pipeline.io import atomic_path

        figures = {f"error_vs_{axis}.png": error_figure({est.stem: result}, axis) for axis in ("length", "speed")}
        figures |= {f"trajectory_{name}.png": trajectory_figure(g, {est.stem: e}, title=name)
                    for name, (g, e) in pairs.items()}
        for name, figure in figures.items():
            with atomic_path(plots / name) as tmp:
                tmp.write_bytes(png_bytes(figure))
        typer.echo(f"plots: {plots}")
