"""The `lsvo` command line (the app layer above `stages/` and `pipeline/`): `lsvo --help` lists it."""

from lsvo_cli import odometry, stages, tools  # noqa: F401  (each registers its commands)
from lsvo_cli.base import app

__all__ = ["app"]


def main() -> None:  # pragma: no cover - console entry
    app()
