"""Prediction: a trained network on a flow store group -> relative motions -> absolute trajectory.

The group's pairs must form a chain (each pair starts at the frame the previous one ended at), as
every variant's do: N pairs give N + 1 poses, one per kept frame of a sub-sampled variant.
Load a checkpoint once with `Predictor.load` to predict several groups; the functions below are
one-call shortcuts.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from pipeline import geometry
from pipeline.datasets.kitti import write_poses
from pipeline.errors import InputError
from pipeline.models import build_model
from pipeline.vo.checkpoints import Checkpoint, load_checkpoint, without_wall_time
from pipeline.vo.device import autocast_dtype, precision_name
from pipeline.vo.loader import Chunk, ChunkLoader, batch_transform, open_sources


@dataclasses.dataclass
class Predictor:
    """A trained network in eval mode (channels-last) and its checkpoint's facts, without weights."""

    model: torch.nn.Module
    facts: Checkpoint
    checkpoint: str

    @classmethod
    def load(
        cls, checkpoint: str | os.PathLike, device: str | torch.device | None = None, arch: str | None = None
    ) -> Predictor:
        """arch: the architecture the caller expects; a checkpoint of another one is an InputError."""
        saved = load_checkpoint(checkpoint)
        if arch is not None and saved.arch != arch:
            raise InputError(f"{checkpoint}: a {saved.arch} checkpoint, not {arch}")
        channels, height, width = saved.input_shape
        model = build_model(saved.arch, (height, width), channels, saved.output_size, saved.network)
        try:
            model.load_state_dict(saved.model)
        except RuntimeError:
            raise InputError(
                f"{checkpoint}: its weights do not fit a {saved.arch} network for {channels}x{height}x{width} input"
            ) from None
        device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        # Forward only: channels-last is faster and safe here (its CPU backward of upconv2 is not, see training).
        model = model.to(device, memory_format=torch.channels_last).eval()
        return cls(model, saved.facts(), os.fspath(checkpoint))

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def autocast(self) -> torch.dtype | None:
        """The compute type of inference: the training's `precision` setting on this device."""
        return autocast_dtype(self.device, self.facts.precision_setting)

    def provenance(self) -> dict:
        """Where and in which precision the network trained (as its checkpoint records) and predicts now, and
        its per-epoch losses (the model is the last epoch's)."""
        history = without_wall_time(self.facts.history)  # checkpoints before 2026-12-18 kept it
        return {"train": {"device": self.facts.device, "precision": self.facts.precision},
                "predict": {"device": self.device.type, "precision": precision_name(self.autocast)},
                "history": history}

    def targets(self, store: str, group: str, batch_size: int = 64) -> np.ndarray:
        """Predicted targets (N, 6|7) float64 of the N pairs of `store`/`group`, in pair order."""
        return self._targets(self._open(store, group), batch_size)

    def trajectory(
        self, store: str, group: str, first_pose: np.ndarray | None = None, batch_size: int = 64
    ) -> np.ndarray:
        """Absolute poses (N + 1, 4, 4) of the group's kept frames: P_0 = first_pose (identity) and
        P_k = P_{k-1} @ T_k with T_k the predicted motion of pair k."""
        source = self._open(store, group)
        pairs = source.pairs
        if len(pairs) > 1 and not np.array_equal(pairs[1:, 0], pairs[:-1, 1]):
            raise InputError(f"{store}/{group}: pairs do not form a chain of frames; no trajectory to integrate")
        return geometry.trajectory_from_targets(self._targets(source, batch_size), first_pose)

    def _open(self, store: str, group: str):
        (source,) = open_sources([(store, group)], need_targets=False)
        expected = list(self.facts.input_shape[1:])
        if list(source.shape[2:]) != expected:
            raise InputError(
                f"{store}/{group}: flow is {source.shape[2]}x{source.shape[3]} (HxW) but {self.checkpoint} "
                f"expects {expected[0]}x{expected[1]}"
            )
        return source

    def _targets(self, source, batch_size: int) -> np.ndarray:
        chunks = [Chunk(0, start, stop) for start, stop in source.chunk_bounds()]
        facts = self.facts
        transform = batch_transform(facts.encoding, facts.flow_scale, "euler", facts.color_max_norm)
        device, amp = self.device, self.autocast
        out = [np.zeros((0, facts.output_size))]
        # The precision the network trained in: bfloat16 convolutions make LS-VO inference 2x faster on a CPU.
        with torch.inference_mode(), torch.autocast(device.type, dtype=amp, enabled=amp is not None):
            for x, _ in ChunkLoader([source], chunks, batch_size, transform).epoch():
                pose, _ = self.model(x.to(device).contiguous(memory_format=torch.channels_last))
                out.append(pose.double().cpu().numpy())
        return np.concatenate(out)


def predict_targets(
    checkpoint: str | os.PathLike, store: str, group: str, device: str | torch.device | None = None,
    batch_size: int = 64, arch: str | None = None,
) -> np.ndarray:
    """`Predictor.load(checkpoint, device, arch).targets(store, group, batch_size)`: (N, 6|7)."""
    return Predictor.load(checkpoint, device, arch).targets(store, group, batch_size)


def predict_trajectory(
    checkpoint: str | os.PathLike, store: str, group: str, first_pose: np.ndarray | None = None,
    device: str | torch.device | None = None, batch_size: int = 64, arch: str | None = None,
) -> np.ndarray:
    """`Predictor.load(checkpoint, device, arch).trajectory(store, group, first_pose)`: (N + 1, 4, 4)."""
    return Predictor.load(checkpoint, device, arch).trajectory(store, group, first_pose, batch_size)


def predict_to_file(
    checkpoint: str | os.PathLike, store: str, group: str, out: str | os.PathLike, **kwargs
) -> np.ndarray:
    """`predict_trajectory(checkpoint, store, group, **kwargs)` written to `out` as a KITTI pose file."""
    poses = predict_trajectory(checkpoint, store, group, **kwargs)
    write_poses(out, poses)
    return poses
