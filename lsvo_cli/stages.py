"""Stage commands: what `dvc repro` runs, one per stage of dvc.yaml; each reads params.yaml."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from lsvo_cli.base import PARAMS, app, command, evaluate_app, flow_app, flownet_app, load
from pipeline.flow import METHODS
from pipeline.variants import VARIANTS

DATASET = typer.Option(None, "--dataset", help="A dataset of params.yaml (dvc.yaml: each of build.datasets); default: `dataset`.")


@command(app, "params")
def params_stage(params: Path = PARAMS) -> None:
    """Stage: params.yaml validated and resolved for its profile -> data/params.resolved.yaml (what DVC compares)."""
    from stages import params as resolve

    resolve.run(load(params))


@command(app, "data")
def data_stage(dataset: Optional[str] = DATASET, params: Path = PARAMS) -> None:
    """Stage: get the raw sequences of a dataset into data/raw/<dataset>.

    Renders the synthetic world, downloads KITTI/Malaga, or imports a local copy, as
    `datasets.<name>.source` in params.yaml says. Output: KITTI layout (Malaga: its own layout).
    """
    from stages import raw

    raw.run(load(params), dataset)


@command(app, "prepare")
def prepare_stage(dataset: Optional[str] = DATASET, params: Path = PARAMS) -> None:
    """Stage: resize every sequence (area interpolation) into data/frames/<dataset>/NN.h5.

    Input: data/raw/<dataset>. Output: one HDF5 frame store per sequence with images, poses,
    timestamps and scaled intrinsics.
    """
    from stages import prepare

    prepare.run(load(params), dataset)


@command(app, "variants")
def variants_stage(dataset: Optional[str] = DATASET, params: Path = PARAMS) -> None:
    """Stage: d1/d2/d3 index lists into the frame stores -> data/variants/<dataset>/index.json."""
    from stages import variants

    variants.run(load(params), dataset)


@command(app, "blur")
def blur_stage(dataset: Optional[str] = DATASET, params: Path = PARAMS) -> None:
    """Stage: Gaussian-blurred d2 frames of the test sequences -> data/variants/<dataset>/blur/."""
    from stages import blur

    blur.run(load(params), dataset)


@command(flow_app, "compute")
def flow_compute(
    method: str = typer.Option(..., help=f"A flow method: {' | '.join(METHODS)}."),
    variant: str = typer.Option(..., help=f"A variant: {' | '.join(VARIANTS)}."),
    dataset: Optional[str] = DATASET,
    params: Path = PARAMS,
    scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address (tcp://host:port); default local threads."),
) -> None:
    """Stage: flow of every group of one variant -> data/flow/<dataset>/<method>/<variant>.zarr.

    Resumes after a crash: chunks already written are kept, only missing ones are computed.
    """
    from stages import flow

    flow.run(load(params), dataset, method, variant, scheduler)


@command(flownet_app, "pretrain")
def flownet_pretrain(params: Path = PARAMS) -> None:
    """Stage: pretrain FlowNet on synthetic pairs with exact flow -> data/models/flownet/flownet.pt.

    Resumes from its last checkpoint.
    """
    from stages import flownet

    flownet.run(load(params))


@command(app, "train")
def train_stage(run: str = typer.Option(..., help="FLOW-ARCH-TRAINING-sSEED, e.g. bf-lsvo-d1d3-s0"), params: Path = PARAMS) -> None:
    """Stage: train one network on one flow store -> data/models/<dataset>/<run>/ (model.pt, log.csv).

    Input: the training groups of the flow store (d1, or d1 + d3). Resumes from its last checkpoint.
    """
    from stages import train

    train.run(load(params), run)


@command(app, "predict")
def predict_stage(run: str = typer.Option(..., help="FLOW-ARCH-TRAINING-sSEED, e.g. bf-lsvo-d1d3-s0"), params: Path = PARAMS) -> None:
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
