"""Training LS-VO / ST-VO on flow store groups: the configuration, the loop, resume.

A run lives in one folder (`pipeline.vo.checkpoints`): while it trains, its resume point is
model.resume.pt; the last epoch's checkpoint becomes model.pt. Rerunning with the same configuration
resumes from the resume point, else from a finished model.pt (a constant-rate run given more
epochs); since the data order and the model's randomness derive from the seed and the epoch number,
an interrupted run ends bit-identical (on CPU) to an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import torch

from pipeline import geometry
from pipeline.geometry import Rotation
from pipeline.io import interactive, progress_bar, retain_freed_memory
from pipeline.models import Arch, Encoding, build_model, input_channels
from pipeline.models.losses import FlowLoss, PoseLoss, total_loss
from pipeline.schedule import learning_rate, set_learning_rate
from pipeline.vo.checkpoints import (
    CHECKPOINT_NAME,
    LOG_NAME,
    RESUME_NAME,
    WALL_TIME,
    Checkpoint,
    load_checkpoint,
    rng_states,
    save_checkpoint,
    set_rng_states,
    with_logged_wall_time,
    without_wall_time,
    write_log,
)
from pipeline.vo.device import autocast_dtype, physical_cores, precision_name
from pipeline.vo.loader import (
    Batch,
    Chunk,
    ChunkLoader,
    batch_transform,
    data_identity,
    open_sources,
    split_chunks,
    target_statistics,
)

log = logging.getLogger(__name__)

LOSS_KEYS = ("loss", "pose", "flow")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides the trained weights (plus `epochs`, which a resumed run may extend).

    Every field comes from params.yaml (`stages.train.config`): flow_loss and flow_weight (lambda) are
    LS-VO's and None for ST-VO.
    Validation: the groups of `val_sequences` (held-out sequences such as "07"), scored every epoch
    (model selection is the last epoch). mirror: left-right mirroring of half the training pairs (`ChunkLoader`), which doubles the data and balances left and right turns.
    lr_schedule: constant, or cosine (`learning_rate`) per batch over all `epochs`; a cosine run
    depends on `epochs`, so only then is it part of the digest and a longer run starts afresh.
    """

    arch: Arch
    epochs: int
    batch_size: int
    lr: float
    lr_schedule: str
    seed: int
    encoding: Encoding
    flow_scale: float
    color_max_norm: float
    rotation: Rotation
    pose_loss: PoseLoss
    beta: float
    flow_loss: FlowLoss | None
    flow_weight: float | None
    buffer_chunks: int | None
    precision: str
    network: str
    mirror: bool
    val_sequences: tuple[str, ...]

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


def train(
    sources: Sequence[tuple[str, str]],
    out_dir: str | os.PathLike,
    config: TrainConfig,
    *,
    device: str | None = None,
    num_threads: int | None = None,
    progress: bool | None = None,
    resume: bool = True,
    checkpoint_seconds: float = 60.0,
) -> list[dict]:
    """Train on the (store, group) `sources`; writes out_dir/model.pt and out_dir/log.csv.

    device: None picks CUDA when present, else CPU; config.precision picks the compute type
    (`autocast_dtype`: "auto" is mixed precision where the device computes half precision natively).
    num_threads: torch CPU threads, default all physical cores. progress: None shows a bar only
    on a terminal outside CI. resume: continue from out_dir/model.resume.pt, else out_dir/model.pt,
    when it was written with the same configuration (`TrainConfig.digest`); another configuration's
    file is ignored. checkpoint_seconds: after an epoch, the resume point is written when this long
    has passed since the last write (and always after the last epoch, then renamed to model.pt): a
    crash loses at most that much work, and short epochs do not each write hundreds of MB (fc1's
    weights and their Adam moments). Returns the per-epoch log rows (also in log.csv).
    """
    out_dir = Path(out_dir)
    session = _setup(sources, config, device, num_threads)
    history, origin = _resume(session, out_dir) if resume else ([], None)
    start = len(history)
    _train_epochs(session, history, out_dir, checkpoint_seconds, interactive() if progress is None else progress)
    if len(history) > start or origin == out_dir / RESUME_NAME:  # the resume point holds the finished run
        os.replace(out_dir / RESUME_NAME, out_dir / CHECKPOINT_NAME)
    if not (out_dir / LOG_NAME).exists() and history:
        write_log(out_dir / LOG_NAME, history)
    return history


@dataclasses.dataclass
class _Session:
    """What a training works with: built by `_setup`, restored by `_resume`, advanced by `_train_epochs`."""

    config: TrainConfig
    sources: Sequence[tuple[str, str]]
    digest: str
    device: torch.device
    amp: torch.dtype | None
    loader: ChunkLoader
    val_loader: ChunkLoader | None
    input_shape: list[int]
    output_size: int
    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler

    @property
    def losses(self) -> dict:
        """The keyword arguments of `total_loss`."""
        config = self.config
        return dict(pose_kind=config.pose_loss, beta=config.beta, flow_kind=config.flow_loss,
                    flow_weight=config.flow_weight)

    def checkpoint(self, history: Sequence[dict]) -> Checkpoint:
        """The record of the state after the epochs of `history`."""
        config = self.config
        return Checkpoint(
            arch=config.arch, input_shape=self.input_shape, output_size=self.output_size,
            encoding=config.encoding, flow_scale=config.flow_scale, color_max_norm=config.color_max_norm,
            rotation=config.rotation, network=config.network, config=dataclasses.asdict(config),
            config_hash=self.digest, device=self.device.type, precision=precision_name(self.amp),
            sources=[list(s) for s in self.sources], epoch=len(history), history=without_wall_time(history),
            model=self.model.state_dict(), optimizer=self.optimizer.state_dict(), scaler=self.scaler.state_dict(),
            rng=rng_states(),
        )

    def restore(self, saved: Checkpoint) -> None:
        """Continue from `saved`: its weights, optimizer, scaler and RNG states."""
        self.model.load_state_dict(saved.model)
        self.optimizer.load_state_dict(saved.optimizer)
        self.scaler.load_state_dict(saved.scaler)
        set_rng_states(saved.rng)


def _setup(
    sources: Sequence[tuple[str, str]], config: TrainConfig, device: str | None, num_threads: int | None
) -> _Session:
    """Threads, device and precision; the loaders of the training and validation chunks; the seeded model
    (standardising its poses by the training targets' statistics), its optimizer and gradient scaler."""
    learning_rate(config.lr, config.lr_schedule, 0, 1)  # an unknown schedule fails before any work
    torch.set_num_threads(num_threads or physical_cores())
    retain_freed_memory()
    device_ = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    amp = autocast_dtype(device_, config.precision)
    groups = open_sources(sources)
    train_chunks, val_chunks = split_chunks(groups, [group for _, group in sources], config.val_sequences)
    height, width = groups[0].shape[2:]
    transform = batch_transform(config.encoding, config.flow_scale, config.rotation, config.color_max_norm)
    loader = ChunkLoader(groups, train_chunks, config.batch_size, transform, shuffle=True, seed=config.seed,
                         buffer_chunks=config.buffer_chunks, mirror=config.mirror)
    val_loader = ChunkLoader(groups, val_chunks, config.batch_size, transform) if val_chunks else None

    input_shape = [input_channels(config.encoding), height, width]
    output_size = geometry.TARGET_SIZE[config.rotation]
    model = _model(groups, train_chunks, config, input_shape, output_size)
    model = model.to(device_, memory_format=torch.channels_last)
    return _Session(
        config=config, sources=sources, digest=config.digest(sources, data_identity(groups)), device=device_,
        amp=amp, loader=loader, val_loader=val_loader, input_shape=input_shape, output_size=output_size, model=model,
        optimizer=torch.optim.Adam(model.parameters(), lr=config.lr, fused=True),
        scaler=torch.amp.GradScaler(device_.type, enabled=amp == torch.float16),
    )


def _model(
    groups: Sequence, train_chunks: Sequence[Chunk], config: TrainConfig, input_shape: list[int], output_size: int
) -> torch.nn.Module:
    """The network, initialised from the seed; unless it is a published one (which regresses the pose
    without standardisation), it standardises poses by the statistics of the training targets."""
    torch.manual_seed(config.seed)
    channels, height, width = input_shape
    model = build_model(config.arch, (height, width), channels, output_size, config.network)
    if config.network != "published":
        mean, scale = target_statistics(groups, train_chunks, config.rotation)
        model.pose.set_target_statistics(torch.from_numpy(mean), torch.from_numpy(scale))
    return model


def _resume(session: _Session, out_dir: Path) -> tuple[list[dict], Path | None]:
    """Restore the first of the resume point and model.pt that this configuration wrote; returns its history
    (with the wall times log.csv recorded) and its path, or no history and None to train afresh."""
    for path in (out_dir / RESUME_NAME, out_dir / CHECKPOINT_NAME):
        if not path.exists():
            continue
        saved = load_checkpoint(path)
        if saved.config_hash != session.digest:
            log.warning("%s: written with another configuration; training afresh", path)
            continue
        session.restore(saved)
        log.info("%s: resuming after epoch %d", path, saved.epoch)
        return with_logged_wall_time(saved.history, out_dir / LOG_NAME), path
    return [], None


def _train_epochs(
    session: _Session, history: list[dict], out_dir: Path, checkpoint_seconds: float, show: bool
) -> None:
    """Train the epochs after those of `history`, appending their rows; writes the resume point after the
    last one and whenever checkpoint_seconds have passed, and log.csv after each."""
    saved = time.perf_counter()
    for epoch in range(len(history), session.config.epochs):
        history.append(_train_epoch(session, epoch, show))
        if epoch + 1 == session.config.epochs or time.perf_counter() - saved >= checkpoint_seconds:
            save_checkpoint(out_dir / RESUME_NAME, session.checkpoint(history))
            saved = time.perf_counter()
        write_log(out_dir / LOG_NAME, history)


def _train_epoch(session: _Session, epoch: int, show: bool) -> dict:
    """Epoch `epoch` (from 0): a training pass at its batches' learning rates, then the validation pass;
    returns its log row (mean losses and wall time)."""
    config, model, loader, val_loader = session.config, session.model, session.loader, session.val_loader
    began = time.perf_counter()
    model.train()
    label = f"epoch {epoch + 1}/{config.epochs}"
    first_step = epoch * len(loader)
    rates = (learning_rate(config.lr, config.lr_schedule, first_step + k, config.epochs * len(loader))
             for k in range(len(loader)))
    train_losses = _run_epoch(model, loader.epoch(epoch), len(loader), session.losses, session.device, session.amp,
                              label, show, optimizer=session.optimizer, scaler=session.scaler, rates=rates)
    row = {"epoch": epoch + 1, **{f"train_{k}": v for k, v in train_losses.items()}}
    if val_loader is not None:
        model.eval()
        with torch.inference_mode():
            val_losses = _run_epoch(model, val_loader.epoch(), len(val_loader), session.losses, session.device,
                                    session.amp, f"{label} val", show)
        row.update({f"val_{k}": v for k, v in val_losses.items()})
    row[WALL_TIME] = round(time.perf_counter() - began, 3)
    log.info("%s: %s", label, ", ".join(f"{k} {v:.6g}" for k, v in row.items() if k != "epoch"))
    return row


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
    with progress_bar(show, label, total) as advance:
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
            advance(text=" ".join(f"{k} {sums[k] / seen:.4g}" for k in LOSS_KEYS))
    return {k: v / max(seen, 1) for k, v in sums.items()}
