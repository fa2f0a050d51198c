"""Tool commands for analysts and users: explicit paths in, files out; no params.yaml."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from lsvo_cli.base import app, command, download_app, flow_app, flownet_app, model_app
from pipeline.errors import InputError
from pipeline.flow import METHODS


@command(app, "synth")
def synth(
    out: Path = typer.Option(Path("data/raw/synthetic"), help="Target folder (KITTI layout)."),
    sequences: int = typer.Option(11, help="Number of sequences, named 00, 01, ..."),
    frames: int = typer.Option(240, help="Frames per sequence (10 Hz)."),
    width: int = 620,
    height: int = 188,
    seed: int = 0,
    workers: int = typer.Option(2, help="Render processes."),
    camera: str = typer.Option("image_0", help="The rendered camera: image_0 (grey, KITTI's) or image_2 (colour)."),
) -> None:
    """Render the built-in synthetic driving world in the KITTI odometry layout.

    Writes sequences/NN/<camera>/*.png, times.txt, calib.txt, gt_depth.h5 (per-frame depth) and
    poses/NN.txt. The same seed gives byte-identical files.
    """
    from pipeline.datasets.synthetic import render_dataset
    from stages.common import quiet

    render_dataset(out, sequences=[f"{i:02d}" for i in range(sequences)], frames=frames, width=width,
                   height=height, seed=seed, workers=workers, progress=not quiet(), camera=camera)


@command(download_app, "kitti")
def download_kitti(
    target: Path = typer.Option(Path("data/raw/kitti"), help="Where the KITTI layout goes."),
    source: Optional[Path] = typer.Option(None, help="Import this local KITTI odometry copy instead of downloading."),
    parts: list[str] = typer.Option(["poses", "calib", "color"], help="Archives: poses, calib, color, gray."),
    sequences: Optional[list[str]] = typer.Option(None, help="Sequence ids (default: all)."),
    copy: bool = typer.Option(False, help="Copy instead of symlinking an imported copy."),
    camera: str = typer.Option("auto", help="Camera folder to validate on import (image_0..image_3, auto)."),
    frames: Optional[int] = typer.Option(
        None, help="Take only the first N frames of each sequence (images, times, poses), e.g. kitti-mini: "
                   "--sequences 00 --frames 300 --camera image_0 --target data/raw/kitti-mini."),
    download_to: Path = typer.Option(
        Path("data/raw/kitti"), help="With --frames and no --source: where the whole archives unpack first."),
) -> None:
    """Download KITTI odometry (resume, checksum, safe extraction) or import a local copy.

    With --frames N the target gets only the first N frames of each sequence, from --source or,
    without it, from a download into --download-to (KITTI serves whole archives only).
    """
    from pipeline.datasets import download
    from stages.common import quiet

    mode = "copy" if copy else "link"
    if source is None and frames is not None:
        if download_to.resolve() == target.resolve():
            raise InputError(f"--frames: --download-to and --target are both {target}; the first frames need a "
                             "target of their own (e.g. --target data/raw/kitti-mini)")
        download.download_kitti(download_to, parts=tuple(parts), sequences=sequences, progress=not quiet())
        source = download_to
    if source is not None:
        download.import_kitti(source, target, sequences=sequences, camera=camera, mode=mode, frames=frames)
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
    method: str = typer.Option("bf", help=f"A flow method: {' | '.join(METHODS)}."),
    size: Optional[str] = typer.Option(None, help="Resize both images to WxH first (e.g. 300x94)."),
    checkpoint: Optional[Path] = typer.Option(None, help="The weights of a method that needs them (flownet)."),
    color_png: Optional[Path] = typer.Option(None, "--png", help="Also write the colour-wheel picture here."),
) -> None:
    """Flow from FIRST to SECOND (pixels, u then v) with any method."""
    import cv2
    import numpy as np

    from pipeline.datasets.sequence import read_image
    from pipeline.flow import compute_flow
    from pipeline.flow.encode import write_flow
    from pipeline.flowcolor import flow_to_color
    from pipeline.imaging import resize

    images = [read_image(p, color=True) for p in (first, second)]
    if images[0].shape != images[1].shape:
        raise InputError(f"{second}: size {images[1].shape[1]}x{images[1].shape[0]} differs from {first}'s "
                         f"{images[0].shape[1]}x{images[0].shape[0]}")
    if size:
        width, height = parse_pair(size)
        images = [resize(im, width, height) for im in images]
    if method not in METHODS:
        raise InputError(f"unknown flow method {method!r}: choose one of {', '.join(METHODS)}")
    kwargs = {"checkpoint": checkpoint} if METHODS[method].checkpoint else {}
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


@command(app, "dvc-yaml")
def dvc_yaml(write: bool = typer.Option(False, "--write", help="Rewrite dvc.yaml instead of checking it.")) -> None:
    """Check that dvc.yaml's derived stages (flow stores, trainings, predictions) are those of the records
    (variants, flow methods, trainings) and that each stage's code dep is its stage module's fingerprint
    (written by `lsvo code`); --write rewrites both (run it after adding a record or a stage)."""
    from lsvo_cli.deps import problems
    from lsvo_cli.dvc_yaml import expected

    path = Path.cwd() / "dvc.yaml"
    text, want = path.read_text(), expected(Path.cwd())
    if write:
        if want != text:
            path.write_text(want)
        typer.echo("dvc.yaml: rewritten" if want != text else "dvc.yaml: already exact")
        return
    if want != text:
        found = problems(Path.cwd()) or ["dvc.yaml: the derived stages differ from the records' (variants, flow methods, trainings)"]
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise InputError(f"{found[0]}{more}: `lsvo dvc-yaml --write` rewrites dvc.yaml")
    typer.echo("dvc.yaml: the derived stages are the records', every stage depends on the fingerprint of its code")


@command(app, "code")
def code() -> None:
    """The `code` stage: write data/code/<module>.txt for each stage module, the md5 and path of
    requirements.lock and of every file its stage command runs (the CLI and the module's import
    closure: lsvo_cli/deps.py); each stage depends on its
    fingerprint, so a stage reruns exactly when the code it runs changes. `md5sum -c` checks one."""
    from lsvo_cli.deps import CODE_DIR, fingerprints
    from pipeline.io import atomic_path

    root = Path.cwd()
    written = fingerprints(root)
    with atomic_path(root / CODE_DIR) as folder:
        folder.mkdir()
        for path, text in written.items():
            (folder / Path(path).name).write_text(text)
    typer.echo(f"{CODE_DIR}: the code of {len(written)} stage modules")
