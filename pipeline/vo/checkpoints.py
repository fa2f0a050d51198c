"""A run's files: ``model.pt`` (the finished training: weights, optimizer, RNG states, history and
everything prediction needs), ``model.resume.pt`` (the resume point while it trains) and ``log.csv``
(one row per epoch, for ``dvc plots``).

Both checkpoints hold one typed record, `Checkpoint`, written by `save_checkpoint` and read by
`load_checkpoint`. The resume point lives beside the output, not in it, because DVC deletes a
(non-persistent) output before it reruns its stage; the finished training renames it to model.pt
(atomically), so no resume point outlives a complete run.

Wall times (an epoch's ``seconds``) go to log.csv only: in model.pt they would make the checkpoints
of two equal trainings differ, and rerun every prediction of a retraining that changed no weight. A
resumed run writes the same bytes as an uninterrupted one too (`canonical`).
"""

from __future__ import annotations

import csv
import dataclasses
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import InputError
from pipeline.geometry import Rotation
from pipeline.io import atomic_path, load_torch, resume_path, save_torch
from pipeline.models import Arch, Encoding

CHECKPOINT_FORMAT = "lsvo-checkpoint/1"
CHECKPOINT_NAME = "model.pt"
RESUME_NAME = resume_path(CHECKPOINT_NAME).name  # model.resume.pt: where a training in progress keeps its state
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


@dataclasses.dataclass(frozen=True, kw_only=True)
class Checkpoint:
    """One training checkpoint; its fields are the file's keys, in their written order.

    Only what prediction needs is required (the fields without a default): checkpoints from before
    network, device and precision were recorded read with the defaults, and one without config_hash
    matches no configuration, so a training never resumes from it."""

    arch: Arch
    input_shape: list[int]  # channels, height, width
    output_size: int
    encoding: Encoding
    flow_scale: float
    color_max_norm: float
    rotation: Rotation
    network: str = "ours"
    config: dict = dataclasses.field(default_factory=dict)  # dataclasses.asdict(TrainConfig)
    config_hash: str = ""  # TrainConfig.digest
    device: str = "unrecorded"
    precision: str = "unrecorded"  # the compute type it trained in (`precision_name`)
    sources: list[list[str]] = dataclasses.field(default_factory=list)
    epoch: int = 0
    history: list[dict] = dataclasses.field(default_factory=list)  # without wall times
    model: Mapping[str, torch.Tensor]
    optimizer: dict = dataclasses.field(default_factory=dict)
    scaler: dict = dataclasses.field(default_factory=dict)
    rng: dict = dataclasses.field(default_factory=dict)

    @property
    def precision_setting(self) -> str:
        """The training's precision setting (`TrainConfig.precision`), "auto" where none was recorded."""
        return self.config.get("precision", "auto")

    def facts(self) -> Checkpoint:
        """This record without weights, optimizer, scaler and RNG states: what describes the network."""
        return dataclasses.replace(self, model={}, optimizer={}, scaler={}, rng={})

    def to_dict(self) -> dict:
        """The dict torch.save writes: the format, then every field; the weights as given (a state_dict
        keeps its `_metadata`), the rest `canonical`: equal trainings, resumed or not, equal bytes."""
        fields = {field.name: getattr(self, field.name) for field in dataclasses.fields(self)}
        state = {"format": CHECKPOINT_FORMAT, **fields}
        return {canonical(key): value if key == "model" else canonical(value) for key, value in state.items()}

    @classmethod
    def from_dict(cls, state: object, path: str | os.PathLike) -> Checkpoint:
        """The record of a loaded checkpoint; InputError naming `path` for another file or missing keys."""
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise InputError(f"{path}: not an LS-VO training checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
        fields = dataclasses.fields(cls)
        required = [field.name for field in fields
                    if field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING]
        missing = [key for key in required if key not in state]
        if missing:
            raise InputError(f"{path}: checkpoint lacks {', '.join(missing)}")
        return cls(**{field.name: state[field.name] for field in fields if field.name in state})


def save_checkpoint(path: str | os.PathLike, checkpoint: Checkpoint) -> None:
    """torch.save `checkpoint` atomically (a crash leaves the previous file)."""
    save_torch(path, checkpoint.to_dict())


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> Checkpoint:
    """A training checkpoint (weights_only load); InputError for a missing or non-checkpoint file."""
    return Checkpoint.from_dict(load_torch(path, map_location), path)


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
