"""Shared helpers of the stage modules: logging, progress and the run names of the experiment matrix."""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from collections.abc import Iterator

log = logging.getLogger("lsvo")

# The paper's experiments: a training set and the test variants it is evaluated on.
TRAININGS = {"d1": ["d1"], "d1d3": ["d1", "d3"]}
TESTS = {"d1": ["d1"], "d1d3": ["d2", "d2blur"]}
ARCHS = ("stvo", "lsvo")


def quiet() -> bool:
    """No progress bars under CI or without a terminal."""
    return bool(os.environ.get("CI")) or not sys.stderr.isatty()


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", datefmt="%H:%M:%S")


def parse_run(run: str) -> tuple[str, str, str]:
    """'bf-lsvo-d1d3' -> ('bf', 'lsvo', 'd1d3'), validated."""
    from pipeline.errors import InputError

    parts = run.split("-")
    if len(parts) != 3 or parts[1] not in ARCHS or parts[2] not in TRAININGS:
        raise InputError(f"bad run name {run!r}: expected FLOW-ARCH-TRAIN with ARCH in {ARCHS}, TRAIN in {tuple(TRAININGS)}")
    return parts[0], parts[1], parts[2]


@contextmanager
def progress_bar(total: int, description: str) -> Iterator:
    """A rich progress bar advancing by the callable it yields; silent when quiet()."""
    if quiet():
        log.info("%s: %d items", description, total)
        yield lambda n=1: None
        return
    from rich.progress import Progress

    with Progress(transient=False) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)
