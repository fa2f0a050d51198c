"""Benchmark: render the default synthetic dataset and report wall time, per-frame cost and size.

    python -m benchmarks.bench_synthetic [--sequences 00 01 ...] [--frames 240] [--workers 2]

Prints one JSON object (also written to benchmarks/results/synthetic.json). The machine is shared:
repeat and take the minimum when comparing.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from pipeline.datasets.synthetic import DEFAULT_SEQUENCES, render_dataset, render_sequence


def folder_size(root: Path, pattern: str) -> int:
    return sum(p.stat().st_size for p in root.rglob(pattern) if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", nargs="+", default=list(DEFAULT_SEQUENCES))
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--width", type=int, default=620)
    parser.add_argument("--height", type=int, default=188)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="keep the dataset here instead of a temp dir")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        # Compile (or load the numba cache) outside the timing, as a warm pipeline would.
        warm = time.perf_counter()
        render_sequence(Path(scratch) / "warm", "00", frames=2, width=32, height=16, progress=False)
        warm = time.perf_counter() - warm
        root = args.out or Path(scratch) / "synthetic"
        start, cpu = time.perf_counter(), os.times()
        render_dataset(root, args.sequences, frames=args.frames, width=args.width, height=args.height,
                       workers=args.workers, progress=True)
        wall, end_cpu = time.perf_counter() - start, os.times()
        frames = args.frames * len(args.sequences)
        cpu_s = (end_cpu.children_user + end_cpu.children_system + end_cpu.user + end_cpu.system
                 - cpu.children_user - cpu.children_system - cpu.user - cpu.system)
        result = {
            "sequences": len(args.sequences), "frames": frames, "size": f"{args.width}x{args.height}",
            "workers": args.workers, "wall_s": round(wall, 1), "wall_ms_per_frame": round(1e3 * wall / frames, 1),
            "cpu_ms_per_frame": round(1e3 * cpu_s / frames, 1), "compile_or_cache_load_s": round(warm, 1),
            "png_mb": round(folder_size(root, "*.png") / 1e6, 1),
            "depth_mb": round(folder_size(root, "gt_depth.h5") / 1e6, 1),
            "load_average": os.getloadavg()[0],
        }
    text = json.dumps(result, indent=1)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "synthetic.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
