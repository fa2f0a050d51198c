"""Training LS-VO / ST-VO on flow store groups: a chunk-aware loader, the loop, checkpoints, resume.

The loader never holds the dataset in memory: each epoch visits the stored chunks in a random
order (seeded by (seed, epoch)), reads `buffer_chunks` whole chunks at a time (the fast access
pattern of a Zarr store), shuffles the pairs within that window and cuts batches, all in a
background thread that keeps `prefetch` batches ready.

A run lives in one folder: ``model.pt`` (the checkpoint, rewritten atomically after every epoch:
model, optimizer, grad scaler, RNG states, epoch, history and everything prediction needs) and
``log.csv`` (one row per epoch, for ``dvc plots``). Rerunning with the same configuration resumes
from the checkpoint; since the data order and the model's randomness derive from the seed and the
epoch number, an interrupted run ends bit-identical (on CPU) to an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np
import torch

from pipeline import geometry
from pipeline.errors import InputError
from pipeline.geometry import Rotation
from pipeline.io import atomic_path, interactive, retain_freed_memory, save_torch
from pipeline.models import (
    DEFAULT_COLOR_MAX_NORM, DEFAULT_FLOW_SCALE, Arch, Encoding, build_model, input_channels, prepare_input,
)
from pipeline.models.losses import FlowLoss, PoseLoss, total_loss

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "lsvo-checkpoint/1"
CHECKPOINT_NAME = "model.pt"
LOG_NAME = "log.csv"
LOSS_KEYS = ("loss", "pose", "flow")
T = TypeVar("T")
Batch = tuple[torch.Tensor, torch.Tensor]


LR_SCHEDULES = ("constant", "cosine")


def learning_rate(lr: float, schedule: str, step: int, steps: int) -> float:
    """Rate of step ``step`` (0-based) of ``steps``: ``lr`` throughout (constant), or the cosine decay
    lr * (1 + cos(pi * step / steps)) / 2 from lr to nearly 0 (cosine; short runs end far lower in
    loss with it)."""
    if schedule == "constant":
        return lr
    if schedule == "cosine":
        return lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))
    raise InputError(f"unknown learning-rate schedule {schedule!r}: expected one of {', '.join(LR_SCHEDULES)}")


def set_learning_rate(optimizer: torch.optim.Optimizer, rate: float) -> None:
    """Every parameter group of `optimizer` at `rate` from its next step on."""
    for group in optimizer.param_groups:
        group["lr"] = rate


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides the trained weights (plus `epochs`, which a resumed run may extend).

    beta None takes the pose loss's own default (20 paper, 50 published); flow_weight is lambda.
    Validation: groups of `val_sequences` (sequence names such as "07"), and/or `val_fraction`
    of every other group's chunks (chosen by the seed). mirror: left-right mirroring of half the
    training pairs (`ChunkLoader`), which doubles the data and balances left and right turns.
    lr_schedule: constant, or cosine (`learning_rate`) per batch over all `epochs`; a cosine run
    depends on `epochs`, so only then is it part of the digest and a longer run starts afresh.
    """

    arch: Arch = "lsvo"
    epochs: int = 50
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0
    encoding: Encoding = "raw"
    flow_scale: float = DEFAULT_FLOW_SCALE
    color_max_norm: float = DEFAULT_COLOR_MAX_NORM
    rotation: Rotation = "euler"
    pose_loss: PoseLoss = "paper"
    beta: float | None = None
    flow_loss: FlowLoss = "signed"
    flow_weight: float = 1.0
    val_sequences: tuple[str, ...] = ()
    val_fraction: float = 0.0
    buffer_chunks: int = 4
    amp: bool = True
    mirror: bool = False
    lr_schedule: str = "constant"

    def digest(self, sources: Sequence[tuple[str, str]], data: Sequence[dict] = ()) -> str:
        """sha256 of the configuration (without `epochs` at a constant rate), of the (store, group) sources and of what
        identifies their content (`data`: each group's flow method, parameters and source checksum),
        so that a resume never continues on weights trained from other flow."""
        fields = dataclasses.asdict(self)
        if self.lr_schedule == "constant":
            fields.pop("lr_schedule")  # digests of constant-rate runs stay what they were
            fields.pop("epochs")
        fields["val_sequences"] = list(self.val_sequences)
        text = json.dumps({"config": fields, "sources": [list(s) for s in sources], "data": list(data)},
                          sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass(frozen=True)
class Chunk:
    """Pairs [start, stop) of source number `source`: one stored chunk, read whole."""

    source: int
    start: int
    stop: int


class ChunkLoader:
    """Batches (x (B, C, H, W) float32, y (B, 6|7) float32) from whole chunks of flow groups.

    groups: objects with ``read(start, stop) -> (flow (n, 2, H, W) pixels, pose_rel (n, 6))``.
    transform: (flow, pose_rel) -> (x, y) numpy arrays, applied per batch in the loader thread.
    With shuffle, epoch e visits the chunks in a random order (seeded by (seed, e)) and shuffles
    the pairs within each window of `buffer_chunks` chunks; without, everything stays in order.
    Every pair appears exactly once per epoch; only the last batch may be short. With `mirror`
    (shuffled loaders only), each pair is mirrored left-right with probability 1/2, flow and target
    together (`mirror_pairs`): the same seeded draws, so a resumed run sees the same data.
    """

    def __init__(
        self,
        groups: Sequence,
        chunks: Sequence[Chunk],
        batch_size: int,
        transform: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
        *,
        shuffle: bool = False,
        seed: int = 0,
        buffer_chunks: int = 4,
        prefetch: int = 2,
        mirror: bool = False,
    ):
        if batch_size < 1 or buffer_chunks < 1:
            raise ValueError(f"batch_size and buffer_chunks must be >= 1, got {batch_size}, {buffer_chunks}")
        self.groups, self.chunks, self.batch_size, self.transform = groups, list(chunks), batch_size, transform
        self.shuffle, self.seed, self.buffer_chunks, self.prefetch = shuffle, seed, buffer_chunks, prefetch
        self.mirror = mirror and shuffle
        self.samples = sum(c.stop - c.start for c in self.chunks)

    def __len__(self) -> int:
        """Batches per epoch."""
        return math.ceil(self.samples / self.batch_size)

    def _rng(self, epoch: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, epoch])

    def chunk_order(self, epoch: int = 0) -> list[Chunk]:
        """The chunks in the order epoch `epoch` reads them."""
        return self._order(self._rng(epoch))

    def _order(self, rng: np.random.Generator) -> list[Chunk]:
        if not self.shuffle:
            return list(self.chunks)
        return [self.chunks[i] for i in rng.permutation(len(self.chunks))]

    def batches(self, epoch: int = 0) -> Iterator[Batch]:
        """The batches of epoch `epoch`, read in the calling thread."""
        rng = self._rng(epoch)
        order = self._order(rng)
        carry_x, carry_y = None, None
        for first in range(0, len(order), self.buffer_chunks):
            parts = [self.groups[c.source].read(c.start, c.stop) for c in order[first:first + self.buffer_chunks]]
            flow, target = np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
            if self.shuffle:
                perm = rng.permutation(len(flow))
                flow, target = flow[perm], target[perm]
            if self.mirror:
                flow, target = mirror_pairs(flow, target, rng.random(len(flow)) < 0.5)
            if carry_x is not None:
                flow, target = np.concatenate([carry_x, flow]), np.concatenate([carry_y, target])
            full = len(flow) - len(flow) % self.batch_size
            for start in range(0, full, self.batch_size):
                yield self._tensors(flow[start:start + self.batch_size], target[start:start + self.batch_size])
            carry_x, carry_y = flow[full:], target[full:]
        if carry_x is not None and len(carry_x):
            yield self._tensors(carry_x, carry_y)

    def epoch(self, epoch: int = 0) -> Iterator[Batch]:
        """`batches(epoch)`, produced in a background thread up to `prefetch` batches ahead."""
        return prefetch(self.batches(epoch), self.prefetch)

    def _tensors(self, flow: np.ndarray, target: np.ndarray) -> Batch:
        x, y = self.transform(flow, target)
        return torch.from_numpy(x), torch.from_numpy(y)


def mirror_pairs(flow: np.ndarray, pose_rel: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs `which` (bool (n,)) of flow (n, 2, H, W) pixels and Euler pose_rel (n, 6) mirrored
    left-right: the flow field flipped along x with u negated, the target by `geometry.mirror_target`."""
    flow, pose_rel = flow.copy(), pose_rel.copy()
    flipped = flow[which, :, :, ::-1]
    flow[which] = flipped * np.array([-1, 1], flow.dtype).reshape(1, 2, 1, 1)
    pose_rel[which] = geometry.mirror_target(pose_rel[which])
    return flow, pose_rel


def prefetch(iterator: Iterator[T], depth: int = 2) -> Iterator[T]:
    """Run `iterator` in a daemon thread, at most `depth` items ahead; its errors re-raise here."""
    items: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                items.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in iterator:
                if not put(item):
                    return
            put(done)
        except BaseException as error:  # noqa: BLE001 - handed to the consumer
            put(_Failure(error))

    thread = threading.Thread(target=work, name="chunk-loader", daemon=True)
    thread.start()
    try:
        while (item := items.get()) is not done:
            if isinstance(item, _Failure):
                raise item.error
            yield item
    finally:
        stop.set()
        thread.join()


@dataclasses.dataclass
class _Failure:
    error: BaseException


def batch_transform(
    encoding: Encoding, flow_scale: float, rotation: Rotation, color_max_norm: float = DEFAULT_COLOR_MAX_NORM
) -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(flow (n, 2, H, W) pixels, pose_rel (n, 6)) -> (network input, float32 targets of `rotation`)."""

    def transform(flow: np.ndarray, pose_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return prepare_input(flow, encoding, flow_scale, color_max_norm), targets_of(pose_rel, rotation)

    return transform


def targets_of(pose_rel: np.ndarray, rotation: Rotation) -> np.ndarray:
    """Stored pose_rel (n, 6) Euler targets -> float32 targets of the `rotation` parameterisation."""
    if rotation != "euler":
        pose_rel = geometry.pose_to_target(geometry.target_to_pose(pose_rel, "euler"), rotation)
    return pose_rel.astype(np.float32)


def data_identity(groups: Sequence) -> list[dict]:
    """What identifies the content of each flow group: its method, parameters and source checksum."""
    keys = ("method", "params", "params_files_sha256", "encoding", "scale", "frame_store_sha256")
    return [{key: group.attrs.get(key) for key in keys} for group in groups]


def target_statistics(groups: Sequence, chunks: Sequence[Chunk], rotation: Rotation) -> tuple[np.ndarray, np.ndarray]:
    """Per-component mean and standard deviation of the training targets (the pose head's frame)."""
    targets = np.concatenate([targets_of(groups[c.source].pose_rel[c.start:c.stop], rotation) for c in chunks])
    return targets.mean(axis=0), np.maximum(targets.std(axis=0), 1e-6).astype(np.float32)


def open_sources(sources: Sequence[tuple[str, str]], need_targets: bool = True) -> list:
    """(store, group) pairs -> opened flow groups, all of one (H, W); InputError otherwise."""
    from pipeline.flowstore import open_flow_group

    if not sources:
        raise InputError("no flow store groups to read")
    groups = [open_flow_group(store, group) for store, group in sources]
    first = groups[0].shape[2:]
    for (store, name), group in zip(sources, groups):
        if group.shape[2:] != first:
            raise InputError(
                f"{store}/{name}: flow size {group.shape[2:]} differs from {sources[0][1]}'s {first}"
            )
        if need_targets and not np.isfinite(group.pose_rel).all():
            raise InputError(f"{store}/{name}: pose_rel has NaN (no ground truth): cannot train on it")
    return groups


def split_chunks(
    groups: Sequence, names: Sequence[str], val_sequences: Sequence[str] = (), val_fraction: float = 0.0, seed: int = 0
) -> tuple[list[Chunk], list[Chunk]]:
    """(train, validation) chunks: whole groups of `val_sequences`, plus `val_fraction` of the
    other groups' chunks (at least one where the fraction is positive and a group has two)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    rng = np.random.default_rng([seed, 1_000_003])
    train, val = [], []
    for index, (group, name) in enumerate(zip(groups, names)):
        chunks = [Chunk(index, start, stop) for start, stop in group.chunk_bounds()]
        if str(group.attrs.get("sequence", name.split("_")[0])) in val_sequences:
            val += chunks
            continue
        held = max(1, round(val_fraction * len(chunks))) if val_fraction > 0 and len(chunks) > 1 else 0
        picked = set(rng.permutation(len(chunks))[:held].tolist())
        val += [c for k, c in enumerate(chunks) if k in picked]
        train += [c for k, c in enumerate(chunks) if k not in picked]
    if not train:
        raise InputError(f"no training data left after holding out validation ({', '.join(names)})")
    return train, val


def physical_cores() -> int:
    """Physical CPU cores (hyper-threads do not speed up convolutions), at least 1."""
    try:
        import psutil

        return max(1, psutil.cpu_count(logical=False) or os.cpu_count() or 1)
    except ImportError:
        return max(1, os.cpu_count() or 1)


def autocast_dtype(device: torch.device) -> torch.dtype | None:
    """The mixed-precision compute type of `device`: float16 on CUDA (with a grad scaler), bfloat16
    on a CPU with native bf16 matrix units (AMX or AVX512-BF16: about 2x faster LS-VO training on
    2 cores), None (float32) elsewhere, where emulated half precision would be slower."""
    if device.type == "cuda":
        return torch.float16
    if device.type == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return None


def cpu_has_native_bf16() -> bool:
    """Whether this CPU advertises AMX-BF16 or AVX512-BF16 (Linux /proc/cpuinfo; False elsewhere)."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def train(
    sources: Sequence[tuple[str, str]],
    out_dir: str | os.PathLike,
    config: TrainConfig = TrainConfig(),
    *,
    device: str | None = None,
    num_threads: int | None = None,
    progress: bool | None = None,
    resume: bool = True,
    checkpoint_seconds: float = 60.0,
) -> list[dict]:
    """Train on the (store, group) `sources`; writes out_dir/model.pt and out_dir/log.csv.

    device: None picks CUDA when present, else CPU; config.amp trains in mixed precision where the
    device computes in half precision natively (`autocast_dtype`).
    num_threads: torch CPU threads, default all physical cores. progress: None shows a bar only
    on a terminal outside CI. resume: continue from out_dir/model.pt when it was written with the
    same configuration (`TrainConfig.digest`); a different configuration starts afresh.
    checkpoint_seconds: after an epoch, the checkpoint is written when this long has passed since
    the last write (and always after the last epoch): a crash loses at most that much work, and
    short epochs do not each write hundreds of MB (fc1's weights and their Adam moments).
    Returns the per-epoch log rows (also in log.csv).
    """
    torch.set_num_threads(num_threads or physical_cores())
    retain_freed_memory()
    device_ = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    amp = autocast_dtype(device_) if config.amp else None
    groups = open_sources(sources)
    names = [group for _, group in sources]
    train_chunks, val_chunks = split_chunks(groups, names, config.val_sequences, config.val_fraction, config.seed)
    height, width = groups[0].shape[2:]
    input_shape = [input_channels(config.encoding), height, width]
    output_size = geometry.TARGET_SIZE[config.rotation]
    transform = batch_transform(config.encoding, config.flow_scale, config.rotation, config.color_max_norm)
    loader = ChunkLoader(groups, train_chunks, config.batch_size, transform, shuffle=True, seed=config.seed,
                         buffer_chunks=config.buffer_chunks, mirror=config.mirror)
    val_loader = ChunkLoader(groups, val_chunks, config.batch_size, transform) if val_chunks else None

    torch.manual_seed(config.seed)
    model = build_model(config.arch, (height, width), input_shape[0], output_size)
    mean, scale = target_statistics(groups, train_chunks, config.rotation)
    model.pose.set_target_statistics(torch.from_numpy(mean), torch.from_numpy(scale))
    model = model.to(device_, memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, fused=True)
    scaler = torch.amp.GradScaler(device_.type, enabled=amp == torch.float16)
    losses = dict(pose_kind=config.pose_loss, beta=config.beta, flow_kind=config.flow_loss,
                  flow_weight=config.flow_weight)

    out_dir = Path(out_dir)
    path = out_dir / CHECKPOINT_NAME
    digest = config.digest(sources, data_identity(groups))
    history: list[dict] = []
    if resume and path.exists():
        state = load_checkpoint(path)
        if state["config_hash"] == digest:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            scaler.load_state_dict(state["scaler"])
            _set_rng_states(state["rng"])
            history = list(state["history"])
            log.info("%s: resuming after epoch %d", path, state["epoch"])
        else:
            log.warning("%s: written with another configuration; training afresh", path)
    show = interactive() if progress is None else progress
    learning_rate(config.lr, config.lr_schedule, 0, 1)  # an unknown schedule fails before any work
    saved = time.perf_counter()
    for epoch in range(len(history), config.epochs):
        began = time.perf_counter()
        model.train()
        label = f"epoch {epoch + 1}/{config.epochs}"
        first_step = epoch * len(loader)
        rates = (learning_rate(config.lr, config.lr_schedule, first_step + k, config.epochs * len(loader))
                 for k in range(len(loader)))
        train_losses = _run_epoch(model, loader.epoch(epoch), len(loader), losses, device_, amp, label, show,
                                  optimizer=optimizer, scaler=scaler, rates=rates)
        row = {"epoch": epoch + 1, **{f"train_{k}": v for k, v in train_losses.items()}}
        if val_loader is not None:
            model.eval()
            with torch.inference_mode():
                val_losses = _run_epoch(model, val_loader.epoch(), len(val_loader), losses, device_, amp,
                                        f"{label} val", show)
            row.update({f"val_{k}": v for k, v in val_losses.items()})
        row["seconds"] = round(time.perf_counter() - began, 3)
        history.append(row)
        log.info("%s: %s", label, ", ".join(f"{k} {v:.6g}" for k, v in row.items() if k != "epoch"))
        if epoch + 1 == config.epochs or time.perf_counter() - saved >= checkpoint_seconds:
            save_checkpoint(path, {
                "format": CHECKPOINT_FORMAT, "arch": config.arch, "input_shape": input_shape,
                "output_size": output_size, "encoding": config.encoding, "flow_scale": config.flow_scale,
                "color_max_norm": config.color_max_norm,
                "rotation": config.rotation, "config": dataclasses.asdict(config), "config_hash": digest,
                "sources": [list(s) for s in sources], "epoch": epoch + 1, "history": history,
                "model": model.state_dict(), "optimizer": optimizer.state_dict(), "scaler": scaler.state_dict(),
                "rng": _rng_states(),
            })
            saved = time.perf_counter()
        write_log(out_dir / LOG_NAME, history)
    if not (out_dir / LOG_NAME).exists() and history:
        write_log(out_dir / LOG_NAME, history)
    return history


def _run_epoch(
    model: torch.nn.Module,
    batches: Iterator[Batch],
    total: int,
    losses: dict,
    device: torch.device,
    amp: torch.dtype | None,
    label: str,
    show: bool,
    optimizer: torch.optim.Optimizer | None = None,
    scaler: torch.amp.GradScaler | None = None,
    rates: Iterator[float] | None = None,
) -> dict[str, float]:
    """One pass; trains when given an optimizer, at the learning rate `rates` yields for each batch
    (None: the optimizer's own). Returns the sample-weighted mean of each loss."""
    sums = dict.fromkeys(LOSS_KEYS, 0.0)
    seen = 0
    with _progress_bar(show, label, total) as advance:
        for x, y in batches:
            x = x.to(device, non_blocking=True, memory_format=torch.channels_last)
            y = y.to(device, non_blocking=True)
            with torch.autocast(device.type, dtype=amp, enabled=amp is not None):
                pose, recon = model(x)
            terms = total_loss(pose, y, recon, x, **losses)
            if optimizer is not None:
                if rates is not None:
                    set_learning_rate(optimizer, next(rates))
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(terms["loss"]).backward()
                scaler.step(optimizer)
                scaler.update()
            seen += len(x)
            for key in LOSS_KEYS:
                sums[key] += float(terms[key].detach()) * len(x)
            advance(" ".join(f"{k} {sums[k] / seen:.4g}" for k in LOSS_KEYS))
    return {k: v / max(seen, 1) for k, v in sums.items()}


@contextlib.contextmanager
def _progress_bar(show: bool, label: str, total: int) -> Iterator[Callable[[str], None]]:
    """Yields advance(text): one step of a rich progress bar with `text` beside it, or a no-op."""
    if not show:
        yield lambda text: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
               TextColumn("{task.fields[losses]}"))
    with Progress(*columns) as bar:
        task = bar.add_task(label, total=total, losses="")
        yield lambda text: bar.update(task, advance=1, losses=text)


def _rng_states() -> dict:
    states = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def _set_rng_states(states: dict) -> None:
    torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """torch.save `state` atomically (a crash leaves the previous checkpoint)."""
    save_torch(path, state)


CHECKPOINT_KEYS = (
    "arch", "input_shape", "output_size", "encoding", "flow_scale", "color_max_norm", "rotation", "model",
)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """A training checkpoint (weights_only load); InputError for a missing or non-checkpoint file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # noqa: BLE001 - torch raises many types for foreign files
        raise InputError(f"{path}: not a readable torch checkpoint ({type(error).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not an LS-VO training checkpoint (format {CHECKPOINT_FORMAT!r} expected)")
    missing = [key for key in CHECKPOINT_KEYS if key not in state]
    if missing:
        raise InputError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return state


def write_log(path: str | os.PathLike, history: Sequence[dict]) -> None:
    """Per-epoch rows as CSV (epoch, train_*, val_*, seconds), written atomically."""
    fields = list(dict.fromkeys(key for row in history for key in row))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)
