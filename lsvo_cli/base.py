"""The `lsvo` app, its command groups and the one wrapper that turns bad input into a one-line error."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import typer

from pipeline.errors import InputError, disk_full

HELP = """The `lsvo` command line: one command per pipeline stage, plus tools for analysts.

Stage commands (what `dvc repro` runs) read `params.yaml`; the tool commands take explicit paths.
Heavy libraries are imported inside the commands so that `lsvo --help` stays fast.
"""

app = typer.Typer(no_args_is_help=True, add_completion=False, help=HELP)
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
