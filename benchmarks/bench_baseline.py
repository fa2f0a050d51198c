"""Monocular geometric VO baseline on real KITTI frames: speed, KITTI metric and scale drift.

Whole kitti_mini sequence (300 grey 1241x376 frames of KITTI 00, about 216 m; `benchmarks.real_data`
says where they are looked for) at full resolution, variants d1 (every frame) and d2 (every 2nd
frame), road-plane scale (the baseline of the tables) and ground-truth scale (diagnosis: rotation
and direction alone). Frames are decoded once beforehand, so ms/frame is the VO alone (minimum of
`--repeats` runs). Prints a table and writes benchmarks/results/baseline.json.

    .venv/bin/python -m benchmarks.bench_baseline [--repeats 1] [--frames 300] [--blur-radius 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from benchmarks.real_data import CAMERA, SEQUENCE, require_real_kitti
from pipeline.datasets.kitti import open_sequence
from pipeline.evaluation.kitti_metric import evaluate_sequences
from pipeline.evaluation.odometry_io import evaluation_json
from pipeline.geometry import relative_pose
from pipeline.io import atomic_path
from pipeline.references.geometric import iter_images, run_mono_vo

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "baseline.json"


def scale_numbers(gt: np.ndarray, est: np.ndarray) -> dict:
    """Path-length ratio, per-step length ratios and drift (last vs first quarter of the steps)."""
    step_gt = np.linalg.norm(relative_pose(gt[:-1], gt[1:])[:, :3, 3], axis=1)
    step_est = np.linalg.norm(relative_pose(est[:-1], est[1:])[:, :3, 3], axis=1)
    ratio = step_est / np.maximum(step_gt, 1e-9)
    quarter = max(len(ratio) // 4, 1)
    return {
        "path_ratio": float(step_est.sum() / step_gt.sum()),
        "step_ratio_p5_p50_p95": [float(v) for v in np.percentile(ratio, [5, 50, 95])],
        "scale_drift_pct": float(100 * (np.median(ratio[-quarter:]) / np.median(ratio[:quarter]) - 1)),
        "end_error_m": float(np.linalg.norm(est[-1, :3, 3] - gt[-1, :3, 3])),
    }


def bench_variant(images: list[np.ndarray], K: np.ndarray, gt: np.ndarray, scale: str, fps: float, repeats: int) -> dict:
    runs = [run_mono_vo(images, K, scale=scale, gt_poses=gt) for _ in range(repeats)]
    result = runs[-1]
    row = {
        "frames": len(images), "failed": result.failed, "reason": result.reason,
        "ms_per_frame": min(r.stats["ms_per_frame"] for r in runs),
        **{k: v for k, v in result.stats.items() if k not in ("scales", "seconds", "ms_per_frame")},
    }
    if result.failed:
        return row
    metric = evaluate_sequences({"00": (gt, result.poses)}, fps=fps)
    row.update(
        segments=metric.segments, t_err_pct=metric.t_err_pct, r_err_deg_per_m=metric.r_err_deg_per_m,
        per_length=evaluation_json(metric)["per_length"], rpe_r_rmse_deg=metric.rpe_r_rmse_deg,
        ate_sim3_rmse_m=metric.ate_sim3_rmse_m, **scale_numbers(gt, result.poses),
    )
    return row


def fmt(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--blur-radius", type=int, default=0,
                        help="also run d2blur: Gaussian kernel 2r+1 at native size, OpenCV's sigma (r=10: 3.5 px)")
    args = parser.parse_args()

    root = require_real_kitti("bench_baseline")
    seq = open_sequence(root, SEQUENCE, CAMERA)
    count = min(args.frames, len(seq))
    frames = list(iter_images(seq.image_paths[:count]))
    K = seq.camera[:, :3]
    variants = {"d1": (1, None), "d2": (2, None)}
    if args.blur_radius > 0:
        kernel = (2 * args.blur_radius + 1,) * 2
        variants["d2blur"] = (2, lambda im: cv2.GaussianBlur(im, kernel, 0))
    rows = {}
    for name, (step, transform) in variants.items():
        kept = list(range(0, count, step))
        images = [frames[i] if transform is None else transform(frames[i]) for i in kept]
        for scale in ("ground", "gt"):
            rows[f"{name}_{scale}"] = bench_variant(images, K, seq.poses[kept], scale, seq.fps / step, args.repeats)

    print(f"{'run':<14}{'ms/frame':>9}{'t_err %':>9}{'r_err deg/m':>12}{'segments':>9}{'path ratio':>11}"
          f"{'drift %':>9}{'end m':>8}{'held':>6}{'fallbk':>7}")
    for name, row in rows.items():
        if row["failed"]:
            print(f"{name:<14}{row['ms_per_frame']:>9.1f}  FAIL: {row['reason']}")
            continue
        print(f"{name:<14}{row['ms_per_frame']:>9.1f}{fmt(row['t_err_pct']):>9}{fmt(row['r_err_deg_per_m'], 4):>12}"
              f"{row['segments']:>9}{row['path_ratio']:>11.3f}{row['scale_drift_pct']:>9.1f}{row['end_error_m']:>8.2f}"
              f"{row['failed_pairs']:>6}{row['scale_fallbacks']:>7}")
    meta = {"data": str(root), "frames": count, "resolution": list(frames[0].shape[::-1]),
            "repeats": args.repeats, "blur_radius": args.blur_radius, "cv2_threads": cv2.getNumThreads(), "note": "shared 2-core machine, timings noisy"}
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"meta": meta, "runs": rows}, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
