"""Training pairs with exact flow from the rendered driving world (for FlowNet pretraining).

Pairs (i, i + k) of random sequences, k drawn from `steps` so that the flow magnitudes of the d1,
d2 and d3 variants are all seen, resized to the network size with area interpolation as the
frames the flow stage reads are, flow from `gt_flow_at_size` with NaN where it is not valid.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import open_sequence
from pipeline.datasets.sequence import read_image
from pipeline.datasets.synthetic.groundtruth import gt_flow_at_size, load_depth
from pipeline.imaging import resize

Pair = tuple[np.ndarray, np.ndarray, np.ndarray]  # img1 (H, W, 3) uint8, img2, flow (2, H, W) float32


def driving_pairs(root: Path, sequences: Sequence[str], width: int, height: int, count: int,
                  steps: Sequence[int] = (1, 2, 3), seed: int = 0, workers: int = 2) -> list[Pair]:
    """`count` deterministic random (img1, img2, flow) pairs at (height, width) from rendered sequences.

    The picks are drawn first, then built on `workers` threads (PNG decoding and the numpy of the
    GT flow release the GIL); the result does not depend on `workers`.
    """
    rng = np.random.default_rng(seed)
    opened = [open_sequence(Path(root), name) for name in sequences]
    picks = []
    for _ in range(count):
        sequence = opened[int(rng.integers(len(opened)))]
        step = int(steps[int(rng.integers(len(steps)))])
        picks.append((sequence, int(rng.integers(len(sequence) - step)), step))

    def build(pick) -> Pair:
        sequence, i, step = pick
        depth = load_depth(root, sequence.name, [i, i + step])
        flow, valid = gt_flow_at_size(depth[0], sequence.poses[i], sequence.poses[i + step], sequence.camera[:, :3],
                                      width, height, depth[1])
        images = [resize(read_image(sequence.image_paths[k], color=True), width, height) for k in (i, i + step)]
        return images[0], images[1], np.where(valid[None], flow, np.nan).astype(np.float32)

    with ThreadPoolExecutor(max(1, workers)) as pool:
        return list(pool.map(build, picks))


def cycle_random(pairs: Sequence[Pair], seed: int = 0) -> Iterator[Pair]:
    """Endless deterministic stream of random picks from `pairs`."""
    rng = np.random.default_rng(seed)
    while True:
        yield pairs[int(rng.integers(len(pairs)))]
