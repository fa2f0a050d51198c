"""The `lsvo` command line: one command per pipeline stage, plus tools for analysts.

Stage commands (what `dvc repro` runs) read `params.yaml`; the tool commands take explicit paths.
Heavy libraries are imported inside the commands so that `lsvo --help` stays fast.
"""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Optional

import typer

from pipeline.errors import InputError, disk_full

app = typer.Typer(no_args_is_help=True, add_completion=False, help=__doc__)
download_app = typer.Typer(no_args_is_help=True, help="Get real datasets: download the official archives or import a local copy.")
flow_app = typer.Typer(no_args_is_help=True, help="Dense optical flow: the flow-store stage and tools to inspect flow.")
flownet_app = typer.Typer(no_args_is_help=True, help="FlowNet weights: import public checkpoints or pretrain on the synthetic world.")
model_app = typer.Typer(no_args_is_help=True, help="The LS-VO and ST-VO networks.")
evaluate_app = typer.Typer(no_args_is_help=True, help="The KITTI odometry metric.")
app.add_typer(download_app, name="download")
app.add_typer(flow_app, name="flow")
app.add_typer(flownet_app, name="flownet")
app.add_typer(model_app, name="model")
app.add_typer(evaluate_app, name="evaluate")

PARAMS = typer.Option(Path("params.yaml"), "--params", help="The params file of the pipeline.")


def command(group: typer.Typer, name: str | None = None):
    """Register a command that turns InputError and a full disk into a one-line error and exit code 1."""

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            from stages.common import record_resources, setup_logging

            setup_logging()
            try:
                with record_resources(" ".join(sys.argv[1:]) or fn.__name__):
                    return fn(*args, **kwargs)
            except InputError as exc:
                typer.echo(f"error: {exc}", err=True)
                raise typer.Exit(1) from None
            except KeyboardInterrupt:
                typer.echo("interrupted: rerun the same command to resume", err=True)
                raise typer.Exit(130) from None
            except Exception as exc:
                if (full := disk_full(exc)) is None:
                    raise
                where = f"{full.filename}: " if full.filename else ""
                typer.echo(f"error: {where}no space left on device: free some and rerun the same command "
                           "(outputs are renamed into place only when complete)", err=True)
                raise typer.Exit(1) from None

        return group.command(name)(wrapper)

    return decorate


def load(params: Path):
    from pipeline.config import Params

    return Params.load(params)


# --- stages -------------------------------------------------------------------------------------


@command(app, "data")
def data_stage(params: Path = PARAMS) -> None:
    """Stage: get the raw sequences of the active dataset into data/raw/<dataset>.

    Renders the synthetic world, downloads KITTI/Malaga, or imports a local copy, as
    `datasets.<name>.source` in params.yaml says. Output: KITTI layout (Malaga: its own layout).
    """
    from stages import raw

    raw.run(load(params))


@command(app, "prepare")
def prepare_stage(params: Path = PARAMS) -> None:
    """Stage: resize every sequence (area interpolation) into data/frames/<dataset>/NN.h5.

    Input: data/raw/<dataset>. Output: one HDF5 frame store per sequence with images, poses,
    timestamps and scaled intrinsics.
    """
    from stages import prepare

    prepare.run(load(params))


@command(app, "variants")
def variants_stage(params: Path = PARAMS) -> None:
    """Stage: d1/d2/d3 index lists into the frame stores -> data/variants/<dataset>/index.json."""
    from stages import variants

    variants.run(load(params))


@command(app, "blur")
def blur_stage(params: Path = PARAMS) -> None:
    """Stage: Gaussian-blurred d2 frames of the test sequences -> data/variants/<dataset>/blur/."""
    from stages import blur

    blur.run(load(params))


@command(flow_app, "compute")
def flow_compute(
    method: str = typer.Option(..., help="bf | dis | farneback | flownet"),
    variant: str = typer.Option(..., help="d1 | d2 | d3 | d2blur"),
    params: Path = PARAMS,
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address (tcp://host:port); default local threads."),
) -> None:
    """Stage: flow of every group of one variant -> data/flow/<dataset>/<method>/<variant>.zarr.

    Resumes after a crash: chunks already written are kept, only missing ones are computed.
    """
    from stages import flow

    flow.run(load(params), method, variant, scheduler)


@command(flownet_app, "pretrain")
def flownet_pretrain(params: Path = PARAMS) -> None:
    """Stage: pretrain FlowNet on synthetic pairs with exact flow -> data/models/flownet/flownet.pt.

    Resumes from its last checkpoint.
    """
    from stages import flownet

    flownet.run(load(params))


@command(app, "train")
def train_stage(run: str = typer.Option(..., help="FLOW-ARCH-TRAIN, e.g. bf-lsvo-d1d3"), params: Path = PARAMS) -> None:
    """Stage: train one network on one flow store -> data/models/<dataset>/<run>/ (model.pt, log.csv).

    Input: the training groups of the flow store (d1, or d1 + d3). Resumes from its last checkpoint.
    """
    from stages import train

    train.run(load(params), run)


@command(app, "predict")
def predict_stage(run: str = typer.Option(..., help="FLOW-ARCH-TRAIN, e.g. bf-lsvo-d1d3"), params: Path = PARAMS) -> None:
    """Stage: trajectories of the test sequences -> data/predictions/<dataset>/<run>/NN_<variant>.txt."""
    from stages import predict

    predict.run(load(params), run)


@command(app, "baseline")
def baseline_stage(params: Path = PARAMS) -> None:
    """Stage: geometric monocular VO (and the trivial references) on the test variants.

    Output: data/predictions/<dataset>/{geometric,zero,constant}/NN_<variant>.txt and status.json.
    """
    from stages import baseline

    baseline.run(load(params))


@command(evaluate_app, "run")
def evaluate_stage(params: Path = PARAMS) -> None:
    """Stage: KITTI metric of every prediction -> data/evaluation/<dataset>/<method>/<variant>.json."""
    from stages import evaluate

    evaluate.run(load(params))


@command(app, "report")
def report_stage(params: Path = PARAMS) -> None:
    """Stage: the paper's tables and figures -> data/report/<dataset>/ (HTML, Markdown, metrics, CSV)."""
    from stages import report

    report.run(load(params))


# --- tools ---------------------------------------------------------------------------------------


@command(app, "synth")
def synth(
    out: Path = typer.Option(Path("data/raw/synthetic"), help="Target folder (KITTI layout)."),
    sequences: int = typer.Option(11, help="Number of sequences, named 00, 01, ..."),
    frames: int = typer.Option(240, help="Frames per sequence (10 Hz)."),
    width: int = 620,
    height: int = 188,
    seed: int = 0,
    workers: int = typer.Option(2, help="Render processes."),
) -> None:
    """Render the built-in synthetic driving world in the KITTI odometry layout.

    Writes sequences/NN/image_2/*.png, times.txt, calib.txt, gt_depth.h5 (per-frame depth) and
    poses/NN.txt. The same seed gives byte-identical files.
    """
    from pipeline.datasets.synthetic import render_dataset
    from stages.common import quiet

    render_dataset(out, sequences=[f"{i:02d}" for i in range(sequences)], frames=frames, width=width,
                   height=height, seed=seed, workers=workers, progress=not quiet())


@command(download_app, "kitti")
def download_kitti(
    target: Path = typer.Option(Path("data/raw/kitti"), help="Where the KITTI layout goes."),
    source: Optional[Path] = typer.Option(None, help="Import this local KITTI odometry copy instead of downloading."),
    parts: list[str] = typer.Option(["poses", "calib", "color"], help="Archives: poses, calib, color, gray."),
    sequences: Optional[list[str]] = typer.Option(None, help="Sequence ids (default: all)."),
    copy: bool = typer.Option(False, help="Copy instead of symlinking an imported copy."),
    camera: str = typer.Option("auto", help="Camera folder to validate on import (image_0..image_3, auto)."),
) -> None:
    """Download KITTI odometry (resume, checksum, safe extraction) or import a local copy."""
    from pipeline.datasets import download
    from stages.common import quiet

    if source is not None:
        download.import_kitti(source, target, sequences=sequences, camera=camera, mode="copy" if copy else "link")
    else:
        download.download_kitti(target, parts=tuple(parts), sequences=sequences, progress=not quiet())


@command(download_app, "malaga")
def download_malaga(
    target: Path = typer.Option(Path("data/raw/malaga"), help="Where the extracts go."),
    source: Optional[Path] = typer.Option(None, help="Import this local copy of the extracts instead of downloading."),
    extracts: Optional[list[str]] = typer.Option(None, help="Extract ids, e.g. 01 02 (default: all)."),
    copy: bool = typer.Option(False, help="Copy instead of symlinking an imported copy."),
) -> None:
    """Download the Malaga 2013 urban extracts or import a local copy (poses: user-supplied NN.txt)."""
    from pipeline.datasets import malaga
    from stages.common import quiet

    if source is not None:
        malaga.import_malaga(source, target, extracts=extracts, mode="copy" if copy else "link")
    else:
        malaga.download_malaga(target, extracts=extracts, progress=not quiet())


def parse_pair(text: str) -> tuple[int, int]:
    """'300x94' -> (300, 94), in the order written."""
    try:
        first, second = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"bad size {text!r}: expected two integers like 300x94") from None
    return first, second


@command(flow_app, "pair")
def flow_pair(
    first: Path = typer.Argument(..., help="First image."),
    second: Path = typer.Argument(..., help="Second image."),
    out: Path = typer.Option(..., help="Output flow: .flo (Middlebury) or .npy (2, H, W)."),
    method: str = typer.Option("bf", help="bf | dis | farneback | flownet"),
    size: Optional[str] = typer.Option(None, help="Resize both images to WxH first (e.g. 300x94)."),
    checkpoint: Optional[Path] = typer.Option(None, help="FlowNet checkpoint (method flownet)."),
    color_png: Optional[Path] = typer.Option(None, "--png", help="Also write the colour-wheel picture here."),
) -> None:
    """Flow from FIRST to SECOND (pixels, u then v) with any method."""
    import cv2
    import numpy as np

    from pipeline.datasets.sequence import read_image
    from pipeline.flow import compute_flow
    from pipeline.flow.encode import flow_to_color, write_flow
    from pipeline.frames import resize

    images = [read_image(p, color=True) for p in (first, second)]
    if images[0].shape != images[1].shape:
        raise InputError(f"{second}: size {images[1].shape[1]}x{images[1].shape[0]} differs from {first}'s "
                         f"{images[0].shape[1]}x{images[0].shape[0]}")
    if size:
        width, height = parse_pair(size)
        images = [resize(im, width, height) for im in images]
    kwargs = {"checkpoint": checkpoint} if method == "flownet" else {}
    flow = compute_flow(images[0][None], images[1][None], method=method, **kwargs)[0]
    write_flow(out, flow)
    if color_png:
        cv2.imwrite(str(color_png), cv2.cvtColor(flow_to_color(flow), cv2.COLOR_RGB2BGR))
    magnitude = np.hypot(flow[0], flow[1])
    typer.echo(f"{out}: {flow.shape[2]}x{flow.shape[1]}, mean |flow| {magnitude.mean():.2f} px, max {magnitude.max():.2f} px")


@command(flow_app, "info")
def flow_info(store: str = typer.Argument(..., help="A flow store (path or fsspec URL).")) -> None:
    """A table of a flow store's groups: shapes, methods, completeness, sizes."""
    from pipeline.flowstore import info_table

    typer.echo(info_table(store))


@command(flow_app, "show")
def flow_show(
    store: str = typer.Argument(..., help="A flow store (path or fsspec URL)."),
    group: str = typer.Argument(..., help="Group, e.g. 08_d1."),
    index: int = typer.Argument(0, help="Pair index within the group."),
    out: Path = typer.Option(Path("flow.png"), help="PNG to write."),
    frames: Optional[Path] = typer.Option(None, help="Frame store to show the two frames from."),
) -> None:
    """A PNG with the colour-wheel picture of one flow field next to its two frames."""
    from pipeline.flowstore import show_png
    from pipeline.io import atomic_path

    with atomic_path(out) as tmp:
        tmp.write_bytes(show_png(store, group, index, frame_store=frames))
    typer.echo(str(out))


@command(flownet_app, "import")
def flownet_import(
    path: Path = typer.Argument(..., help="A public FlowNetS/FlowNetC checkpoint (.pth / .pth.tar)."),
    source: str = typer.Option(..., help="clement | clement-caffe | nvidia (decides the input normalisation)."),
    out: Path = typer.Option(Path("data/models/flownet/flownet.pt"), help="The project checkpoint to write."),
) -> None:
    """Convert a public FlowNet checkpoint into the project's checkpoint format."""
    from pipeline.flow.flownet.checkpoints import import_checkpoint

    info = import_checkpoint(path, source, out)
    typer.echo(json.dumps(info, indent=1, default=str))


@command(model_app, "summary")
def model_summary(
    arch: str = typer.Option("lsvo", help="lsvo | stvo"),
    input: str = typer.Option("94x300", "--input", help="Input HEIGHTxWIDTH."),
    channels: int = typer.Option(2, help="2 (raw u, v) or 3 (colour wheel)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Layer output shapes and parameter counts of a network."""
    from pipeline.models.summary import render_summary, summarize

    summary = summarize(arch, input_hw=parse_pair(input), channels=channels)
    typer.echo(json.dumps(summary, indent=1) if as_json else render_summary(summary))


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


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
