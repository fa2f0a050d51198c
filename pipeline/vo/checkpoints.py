"""A run's files: ``model.pt`` (weights, optimizer, RNG states, history and everything prediction
needs; written atomically) and ``log.csv`` (one row per epoch, for ``dvc plots``).

Wall times (an epoch's ``seconds``) go to log.csv only: in model.pt they would make the checkpoints
of two equal trainings differ, and rerun every prediction of a retraining that changed no weight. A
resumed run writes the same bytes as an uninterrupted one too (`canonical`).
"""

from __future__ import annotations

import csv
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import InputError
from pipeline.io import atomic_path, load_torch, save_torch

CHECKPOINT_FORMAT = "lsvo-checkpoint/1"
CHECKPOINT_NAME = "model.pt"
LOG_NAME = "log.csv"


def rng_states() -> dict:
    states = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: dict) -> None:
    torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def canonical(value: Any) -> Any:
    """`value` with every str interned and every dict, list and tuple rebuilt; tensors as they are.

    Pickle writes an object once and refers back to it after, so two equal states pickle to equal bytes
    only if their equal strings and containers are shared alike. A resumed training's optimizer groups
    and history come back from the unpickled checkpoint, each key its own string ('lr' apart from the
    config's 'lr'): made canonical, both runs share every equal string and no container.
    """
    if isinstance(value, str):
        return sys.intern(value)
    if isinstance(value, dict):
        return type(value)((canonical(k), canonical(v)) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return type(value)(canonical(v) for v in value)
    return value


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """torch.save `state` atomically (a crash leaves the previous checkpoint); the weights as given (a
    state_dict keeps its `_metadata`), the rest `canonical`: equal trainings, resumed or not, equal bytes."""
    save_torch(path, {key: value if key == "model" else canonical(value) for key, value in state.items()})


CHECKPOINT_KEYS = (
    "arch", "input_shape", "output_size", "encoding", "flow_scale", "color_max_norm", "rotation", "model",
)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """A training checkpoint (weights_only load); InputError for a missing or non-checkpoint file."""
    path = Path(path)
    state = load_torch(path, map_location)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not an LS-VO training checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
    missing = [key for key in CHECKPOINT_KEYS if key not in state]
    if missing:
        raise InputError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return state


WALL_TIME = "seconds"


def without_wall_time(history: Sequence[dict]) -> list[dict]:
    """The per-epoch rows as a checkpoint keeps them: everything but the wall time."""
    return [{k: v for k, v in row.items() if k != WALL_TIME} for row in history]


def with_logged_wall_time(history: Sequence[dict], log: str | os.PathLike) -> list[dict]:
    """Checkpoint rows with the wall time that `log` (a log.csv) recorded for their epoch, where it has one."""
    logged = {}
    if Path(log).is_file():
        with open(log, newline="") as handle:
            logged = {int(row["epoch"]): float(row[WALL_TIME]) for row in csv.DictReader(handle) if row.get(WALL_TIME)}
    return [{**row, WALL_TIME: logged[row["epoch"]]} if row["epoch"] in logged else dict(row) for row in history]


def write_log(path: str | os.PathLike, history: Sequence[dict]) -> None:
    """Per-epoch rows as CSV (epoch, train_*, val_*, seconds), written atomically."""
    fields = list(dict.fromkeys(key for row in history for key in row))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)
