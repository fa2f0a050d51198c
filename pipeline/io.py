"""Output and process helpers every layer shares: atomic and resumable output, per-core and per-process maps,
progress bars.

Atomic output writes to a temporary name beside the target and renames it when complete: a crash
or Ctrl-C leaves either the previous file or nothing, never a half-written output. Resumable output
does the same from a work path that survives the crash (``<stem>.resume<suffix>``), to continue from.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import TypeVar

from pipeline.errors import InputError

T = TypeVar("T")
R = TypeVar("R")


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path (file or folder) next to `final`; rename it to `final` on success.

    The temporary name keeps the suffix (``name.partial-<pid>.h5``) so that libraries that pick a
    format by extension still work. An existing `final` is replaced; on error the temporary is removed.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f"{final.stem}.partial-{os.getpid()}{final.suffix}")
    remove_path(tmp)
    try:
        yield tmp
        if final.is_dir() and not final.is_symlink():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        remove_path(tmp)
        raise


def resume_path(final: str | os.PathLike) -> Path:
    """Where unfinished work on `final` is kept between runs: ``model.pt`` -> ``model.resume.pt``."""
    final = Path(final)
    return final.with_name(f"{final.stem}.resume{final.suffix}")


@contextlib.contextmanager
def resumable_path(final: str | os.PathLike) -> Iterator[Path]:
    """Yield `resume_path(final)` to build `final` in; rename it to `final` on success.

    Unlike `atomic_path`, the work path is kept when the body fails or is killed, so that a rerun
    continues where it stopped: for outputs that DVC deletes before rerunning their stage (a resume
    point inside the output would be deleted with it) and restores from its cache when their
    configuration has run before (which it cannot do for a ``persist`` output).
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    work = resume_path(final)
    yield work
    remove_path(final)
    os.replace(work, final)


def remove_path(path: Path) -> None:
    """Remove a file, link or folder if it exists."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def interactive() -> bool:
    """Whether a person is watching: stderr is a terminal and CI is not set (progress bars only then)."""
    import sys

    return os.environ.get("CI", "").lower() in ("", "0", "false", "no") and sys.stderr.isatty()


def retain_freed_memory() -> bool:
    """Make glibc keep freed memory for reuse instead of returning it to the kernel.

    glibc serves every block over 32 MB (a training step's activations and gradients) with mmap and
    unmaps it on free, so each step faults hundreds of MB back in: half of a training process's CPU
    time went to the kernel on 2 cores (ST-VO epochs 15 s -> 8 s with this). Disables mmap for
    allocations and raises the trim threshold to 1 GiB; the price is a heap that stays at its peak
    size. Returns False where there is no glibc (other C libraries, other systems): nothing changes.
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_max = -1, -4
    return bool(mallopt(m_mmap_max, 0)) and bool(mallopt(m_trim_threshold, 1 << 30))


def sha256_file(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            digest.update(chunk)
    return digest.hexdigest()


def save_torch(path: str | os.PathLike, obj: object) -> None:
    """torch.save `obj` atomically. Written through a file object: torch names the archive inside the
    file after the file it is given, so saving to the temporary name would make the bytes differ
    from run to run (the name holds the pid)."""
    import torch

    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        torch.save(obj, handle)


def load_torch(path: str | os.PathLike, map_location: object = "cpu") -> object:
    """torch.load of plain tensors and containers only (`weights_only=True`: a checkpoint cannot run
    code); InputError naming the file for a missing file, a file of pickled Python objects (with the
    first class torch refused) or one torch cannot read at all."""
    import pickle

    import torch

    if not Path(path).is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # noqa: BLE001 - torch raises many types for foreign files
        refused = re.search(r"Unsupported global: GLOBAL (\S+)", str(error)) if isinstance(error, pickle.UnpicklingError) else None
        if refused:
            raise InputError(f"{path}: not plain weights: it holds Python objects a safe load refuses "
                             f"(the class {refused[1]})") from None
        raise InputError(f"{path}: not a readable PyTorch file ({type(error).__name__})") from None


def map_per_core(function: Callable[[T], R], items: Sequence[T]) -> list[R]:
    """[function(item) for item in items], in order, on a thread per core (at most one per item):
    for work that releases the GIL (OpenCV, numba nogil kernels, PNG decoding). Errors re-raise here.
    A single item runs in the calling thread (a one-pair Brox call, one sequence)."""
    items = list(items)
    if len(items) <= 1:
        return [function(item) for item in items]
    with ThreadPoolExecutor(min(len(items), os.cpu_count() or 1)) as pool:
        return list(pool.map(function, items))


def map_per_process(function: Callable[[T], R], items: Sequence[T], workers: int | None = None) -> list[R]:
    """[function(item) for item in items], in order, on `workers` processes (default: one per core, at most
    one per item): for Python-bound work that holds the GIL (evo's per-pair numpy, the numba renderer's
    per-sequence setup). Spawned, not forked: a fork would copy the threads of OpenMP and friends in a
    broken state. `function` and the items must pickle (a module-level function or a partial of one).
    One worker runs everything in the calling process. Errors re-raise here."""
    items = list(items)
    workers = min(len(items), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [function(item) for item in items]
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        return list(pool.map(function, items))


@contextlib.contextmanager
def progress_bar(show: bool, label: str, total: int) -> Iterator[Callable[..., None]]:
    """Yields advance(n=1, text=""): n steps of a rich progress bar with `text` (e.g. running losses)
    beside it, or a no-op when not `show`. rich is the project's one progress-bar library."""
    if not show:
        yield lambda n=1, text="": None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
               TextColumn("{task.fields[losses]}"))
    with Progress(*columns) as bar:
        task = bar.add_task(label, total=total, losses="")
        yield lambda n=1, text="": bar.update(task, advance=n, losses=text)
