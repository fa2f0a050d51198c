"""Flow accuracy and speed: BF (both presets), DIS, Farneback and (once the pipeline has trained it)
the embedded FlowNet at the pipeline's 300x94.

Accuracy: end-point error against the real Middlebury stereo pair shipped with scikit-image
(``skimage.data.stereo_motorcycle``: flow left -> right is minus the disparity, v = 0), and against
the synthetic world's ground-truth flow at steps 1-3 on its training (00-07, 24 pairs a step) and
test (08-10, 24 pairs a step) sequences, when the pipeline has rendered and prepared them.
Speed: milliseconds per pair at batch sizes 1 and 64 (best of a few repeats: the machine is shared).

Run from the project root: ``python -m benchmarks.bench_flow``; prints a table and writes
``benchmarks/results/flow.json``.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from pipeline.flow import compute_flow
from pipeline.io import atomic_path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "flow.json"
SYNTHETIC = ROOT / "data" / "raw" / "synthetic"
FRAMES = ROOT / "data" / "frames" / "synthetic"
SIZE = (94, 300)  # (height, width) of the pipeline's flow
CASES = {  # name -> (method, params)
    "bf": ("bf", {"preset": "pipeline"}),
    "bf-opencv": ("bf", {"preset": "opencv"}),
    "dis-medium": ("dis", {"preset": "medium"}),
    "farneback": ("farneback", {}),
}


def cases() -> dict:
    """CASES, plus ``flownet`` with the pipeline's settings (`flow.flownet` of params.yaml) when its
    checkpoint exists."""
    from pipeline.config import Params

    flownet = Params.load(ROOT / "params.yaml").flow.method_params("flownet")
    checkpoint = ROOT / flownet.pop("checkpoint")
    flownet.pop("batch_size", None)  # the benchmark sets its own
    if not checkpoint.is_file():
        return CASES
    return {**CASES, "flownet": ("flownet", {"checkpoint": str(checkpoint), **flownet})}


def motorcycle_pair(height: int = SIZE[0], width: int = SIZE[1]):
    """The Middlebury motorcycle stereo pair resized to (height, width), with its true flow.

    Returns first, second (1, H, W, 3) uint8 RGB, flow (2, H, W) float32 (u = -disparity * width / W0,
    v = 0) and valid (H, W) bool: pixels whose whole footprint had a finite disparity.
    """
    from skimage.data import stereo_motorcycle

    left, right, disparity = stereo_motorcycle()
    known = np.isfinite(disparity)
    coverage = cv2.resize(known.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    total = cv2.resize(np.where(known, disparity, 0).astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    valid = coverage > 0.999
    u = np.where(valid, -total / np.maximum(coverage, 1e-6) * width / disparity.shape[1], 0.0)
    flow = np.stack([u, np.zeros_like(u)]).astype(np.float32)
    frames = [cv2.resize(x, (width, height), interpolation=cv2.INTER_AREA)[None] for x in (left, right)]
    return frames[0], frames[1], flow, valid


def endpoint_error(flow: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean end-point error (pixels) of (..., 2, H, W) flow over the valid pixels."""
    err = np.sqrt(((np.asarray(flow) - truth) ** 2).sum(axis=-3))
    return float(err[np.broadcast_to(valid, err.shape)].mean() if valid is not None else err.mean())


SPLITS = {"train": (3, ("00", "01", "02", "03", "04", "05", "06", "07")), "test": (8, ("08", "09", "10"))}
STEPS = (1, 2, 3)


def synthetic_pairs(split: str, step: int):
    """Pairs (i, i + step) spread evenly over the synthetic world's sequences of `split` (the pairs
    per sequence and the sequences in SPLITS), read from the pipeline's 300x94 frame stores
    (`data/frames/synthetic`, what the flow stage sees), with their true flow and validity:
    (first, second (N, H, W, 3) uint8 RGB, flow (N, 2, H, W), valid (N, H, W)), or None without them."""
    from pipeline.datasets.synthetic import sequence_gt_flow
    from pipeline.frames import FrameStore

    per_sequence, sequences = SPLITS[split]
    found = [s for s in sequences if (FRAMES / f"{s}.h5").is_file() and (SYNTHETIC / "sequences" / s).is_dir()]
    if not found:
        return None
    height, width = SIZE
    firsts, seconds, flows, valids = [], [], [], []
    for name in found:
        with FrameStore(FRAMES / f"{name}.h5") as store:
            for i in np.linspace(0, len(store) - 1 - step, per_sequence).astype(int):
                first, second = store.read([i, i + step])
                firsts.append(first)
                seconds.append(second)
                flow, valid = sequence_gt_flow(SYNTHETIC, name, int(i), int(i) + step, width, height)
                flows.append(flow)
                valids.append(valid)
    return np.stack(firsts), np.stack(seconds), np.stack(flows), np.stack(valids)


def time_per_pair(method: str, params: dict, first: np.ndarray, second: np.ndarray, repeats: int = 3) -> float:
    """Best-of-``repeats`` milliseconds per pair of one compute_flow call on the whole batch."""
    compute_flow(first[:1], second[:1], method, **params)  # warm-up: JIT compile, caches
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        compute_flow(first, second, method, batch_size=len(first), **params)
        best = min(best, time.perf_counter() - start)
    return 1e3 * best / len(first)


def run(batch_sizes: tuple[int, ...] = (1, 64)) -> dict:
    first, second, truth, valid = motorcycle_pair()
    results = {"size": list(SIZE), "machine": _machine(), "cases": {}}
    synthetic = {(split, step): synthetic_pairs(split, step) for split in SPLITS for step in STEPS}
    for name, (method, params) in cases().items():
        row = {"method": method, "params": params}
        row["motorcycle_epe"] = endpoint_error(compute_flow(first, second, method, **params)[0], truth, valid)
        for (split, step), pairs in synthetic.items():
            if pairs is not None:
                a, b, flows, masks = pairs
                row[f"{split}_epe_step{step}"] = endpoint_error(compute_flow(a, b, method, **params), flows, masks)
        for size in batch_sizes:
            row[f"ms_per_pair_b{size}"] = time_per_pair(method, params, np.repeat(first, size, 0),
                                                        np.repeat(second, size, 0))
        results["cases"][name] = row
    return results


def _machine() -> dict:
    import torch

    return {"cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "platform": platform.platform(),
            "load_average": list(os.getloadavg()), "cuda": torch.cuda.is_available()}


def print_table(results: dict) -> None:
    cases = results["cases"]
    columns = [c for c in next(iter(cases.values())) if c not in ("method", "params")]
    print(f"{'case':<11}" + "".join(f"{c:>17}" for c in columns))
    for name, row in cases.items():
        print(f"{name:<11}" + "".join(f"{row[c]:>17.2f}" for c in columns))
    print(f"machine: {results['machine']}")


def main() -> None:
    results = run()
    print_table(results)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps(results, indent=2))
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
