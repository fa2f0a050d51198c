"""Shared helpers of the stage modules: logging, progress bars and the resource log."""

from __future__ import annotations

import json
import logging
import os
import resource
import time
from collections.abc import Iterator
from contextlib import contextmanager

from pipeline import experiments
from pipeline.config import Dataset
from pipeline.io import interactive
from pipeline.io import progress_bar as io_progress_bar

log = logging.getLogger("lsvo")


def open_sequences(spec: Dataset) -> list:
    """The raw sequences (`pipeline.datasets.RawSequence`) of dataset `spec`, validated, in params order."""
    from pipeline.datasets import open_raw_sequence

    return [open_raw_sequence(spec.layout, experiments.raw_dir(spec.name), name, spec.camera, spec.poses,
                              dataset=spec.name) for name in spec.sequences]


def quiet() -> bool:
    """No progress bars under CI or without a terminal."""
    return not interactive()


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", datefmt="%H:%M:%S")


@contextmanager
def progress_bar(total: int, description: str) -> Iterator:
    """`pipeline.io.progress_bar`'s advance(n=1); when quiet(), one log line instead of a bar."""
    if quiet():
        log.info("%s: %d items", description, total)
    with io_progress_bar(not quiet(), description, total) as advance:
        yield advance


@contextmanager
def record_resources(command: str) -> Iterator[None]:
    """Log a command's wall time, CPU time (its own and its child processes') and peak memory; append
    them, with the start time (Unix seconds), as JSON to $LSVO_STAGE_LOG if set.

    `make run` sets it so that the benchmarks can report every stage of a real pipeline run.
    """
    began, started = time.time(), time.perf_counter()
    yield
    seconds = time.perf_counter() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cpu = sum(getattr(resource.getrusage(who), field) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
              for field in ("ru_utime", "ru_stime"))
    log.log(logging.INFO if os.environ.get("LSVO_STAGE_LOG") else logging.DEBUG,
            "%s: %.1f s (CPU %.1f s), peak memory %.0f MB", command, seconds, cpu, peak_mb)
    if os.environ.get("LSVO_STAGE_LOG"):
        row = {"command": command, "seconds": round(seconds, 2), "cpu_seconds": round(cpu, 2),
               "peak_mb": round(peak_mb), "started": round(began, 2)}
        with open(os.environ["LSVO_STAGE_LOG"], "a") as out:
            out.write(json.dumps(row) + "\n")
