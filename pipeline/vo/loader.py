"""Batches from flow store groups: whole chunks read in a seeded order, shuffled in a window, prefetched.

Each epoch visits the stored chunks in a random order (seeded by (seed, epoch)), reads
`buffer_chunks` whole chunks at a time (the fast access pattern of a Zarr store; None: every
chunk, one window over the whole training set), shuffles the pairs within that window and cuts
batches, all in a background thread that keeps `prefetch` batches ready. A window bounds the
memory held (for a training set that does not fit); the whole set shuffles best (README: Which
data made each choice).
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import TypeVar

import numpy as np
import torch

from pipeline import geometry
from pipeline.errors import InputError
from pipeline.geometry import Rotation
from pipeline.models import Encoding, prepare_input

T = TypeVar("T")
Batch = tuple[torch.Tensor, torch.Tensor]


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
    the pairs within each window of `buffer_chunks` chunks (None: all of them); without, everything
    stays in order.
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
        buffer_chunks: int | None = None,
        prefetch: int = 2,
        mirror: bool = False,
    ):
        if batch_size < 1 or (buffer_chunks is not None and buffer_chunks < 1):
            raise ValueError(f"batch_size and buffer_chunks must be >= 1, got {batch_size}, {buffer_chunks}")
        self.groups, self.chunks, self.batch_size, self.transform = groups, list(chunks), batch_size, transform
        self.shuffle, self.seed, self.prefetch = shuffle, seed, prefetch
        self.buffer_chunks = buffer_chunks or max(1, len(self.chunks))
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
    encoding: Encoding, flow_scale: float, rotation: Rotation, color_max_norm: float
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


def split_chunks(groups: Sequence, names: Sequence[str],
                 val_sequences: Sequence[str]) -> tuple[list[Chunk], list[Chunk]]:
    """(train, validation) chunks: the groups of `val_sequences` (sequence names such as "07", a held-out
    sequence: neighbouring pairs of one drive would leak into each other) validate, the rest train."""
    train, val = [], []
    for index, (group, name) in enumerate(zip(groups, names)):
        chunks = [Chunk(index, start, stop) for start, stop in group.chunk_bounds()]
        held = str(group.attrs.get("sequence", name.split("_")[0])) in val_sequences
        (val if held else train).extend(chunks)
    if not train:
        raise InputError(f"no training data left after holding out validation ({', '.join(names)})")
    return train, val
