"""FlowNetS / FlowNetC speed per pair (and, given a checkpoint, accuracy).

Times `infer_flow` end to end (resize to the network size, normalise, network, flow back to the
input size) on random frames of the LS-VO size 94x300 (network 128x384), batch 1 and 8, and keeps
the fastest of a few repeats. With ``--checkpoint MODEL.pt`` it also reports the EPE on held-out
chairs pairs and on scikit-image's motorcycle stereo pair, both at 94x300.

    python benchmarks/bench_flownet.py [--device cpu] [--checkpoint MODEL.pt]

Writes benchmarks/results/flownet.json.
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.flow.flownet import infer_flow, network_size
from pipeline.flow.flownet.checkpoints import load_checkpoint, random_model
from pipeline.flow.flownet.pretrain import chairs_test_pairs, mean_epe
from pipeline.io import atomic_path

RESULTS = Path(__file__).resolve().parent / "results" / "flownet.json"


def time_variant(variant: str, batch_size: int, input_size: tuple[int, int], repeats: int, device: str) -> float:
    """Fastest wall time per pair in milliseconds over ``repeats`` runs (after one warm-up)."""
    model, info = random_model(variant)
    frames = np.random.default_rng(0).integers(0, 256, (2, batch_size, *input_size, 3), dtype=np.uint8)
    infer_flow(model, info, frames[0], frames[1], device=device, batch_size=batch_size)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        infer_flow(model, info, frames[0], frames[1], device=device, batch_size=batch_size)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return 1000 * best / batch_size


def motorcycle_pair(height: int = 94, width: int = 300):
    """scikit-image's motorcycle stereo pair resized to (height, width): left, right, flow, valid.

    Flow left -> right is (-disparity, 0); u is scaled by width / W; non-finite disparity is masked.
    """
    from skimage.data import stereo_motorcycle

    left, right, disparity = stereo_motorcycle()
    h, w = disparity.shape
    valid = np.isfinite(disparity)
    u = -np.where(valid, disparity, 0).astype(np.float32) * (width / w)
    u = cv2.resize(u, (width, height), interpolation=cv2.INTER_NEAREST)
    valid = cv2.resize(valid.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)
    left, right = (cv2.resize(im, (width, height), interpolation=cv2.INTER_AREA) for im in (left, right))
    return left, right, np.stack([u, np.zeros_like(u)]), valid


def accuracy(checkpoint: Path, device: str, n_pairs: int) -> dict:
    """EPE (pixels at 94x300) of a checkpoint on chairs test pairs and the motorcycle pair."""
    model, info = load_checkpoint(checkpoint)
    pairs = chairs_test_pairs(n_pairs, 94, 300)
    left, right, truth, valid = motorcycle_pair()
    flow = infer_flow(model, info, left[None], right[None], device=device)[0]
    return {
        "checkpoint": str(checkpoint),
        "chairs_pairs": n_pairs,
        "chairs_epe": mean_epe(model, info, pairs, device=device),
        "chairs_zero_flow_epe": float(np.mean([np.linalg.norm(p[2], axis=0).mean() for p in pairs])),
        "motorcycle_epe": float(np.linalg.norm(flow - truth, axis=0)[valid].mean()),
        "motorcycle_zero_flow_epe": float(np.abs(truth[0])[valid].mean()),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--input-size", type=int, nargs=2, default=[94, 300], metavar=("H", "W"))
    parser.add_argument("--checkpoint", type=Path, help="also report EPE of this project checkpoint")
    parser.add_argument("--chairs-pairs", type=int, default=16)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    input_size = tuple(args.input_size)
    timings = [
        {
            "variant": variant,
            "batch_size": batch,
            "input_size": list(input_size),
            "network_size": list(network_size(*input_size)),
            "ms_per_pair": time_variant(variant, batch, input_size, args.repeats, args.device),
        }
        for variant in ("S", "C")
        for batch in args.batch_sizes
    ]
    print(f"FlowNet on {args.device}, input {input_size[0]}x{input_size[1]} -> network "
          f"{timings[0]['network_size'][0]}x{timings[0]['network_size'][1]}, min of {args.repeats} repeats")
    print(f"{'variant':>8} {'batch':>6} {'ms per pair':>12}")
    for row in timings:
        print(f"{'FlowNet' + row['variant']:>8} {row['batch_size']:>6} {row['ms_per_pair']:>12.1f}")

    results = {
        "device": args.device,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "repeats": args.repeats,
        "timings": timings,
    }
    if args.checkpoint is not None:
        results["accuracy"] = accuracy(args.checkpoint, args.device, args.chairs_pairs)
        print(json.dumps(results["accuracy"], indent=2))
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
