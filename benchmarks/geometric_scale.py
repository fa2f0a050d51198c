"""The geometric baseline's road-scale settings on the synthetic training and validation drives.

Runs the mono VO (`pipeline.references.geometric`, road-plane scale) on the raw frames of a workspace
that ran `lsvo data` (default: this checkout's data/raw/synthetic), on the training and validation
sequences of params.yaml (never the test drives), d1 and d2, for the default settings and the
alternatives of the README's road-scale table that the current code expresses (a fixed pitch is a
warm-up that never ends; the free-plane rows belong to 2217643's code). Per setting: the KITTI metric
pooled over the drives, and the runs that failed, with their reasons.

    .venv/bin/python -m benchmarks.geometric_scale [--raw PATH] [--only NAME ...]

Prints the table and writes benchmarks/results/geometric_scale.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import cv2

from pipeline.config import Params
from pipeline.datasets import open_raw_sequence
from pipeline.evaluation.kitti_metric import evaluate_sequences
from pipeline.io import atomic_path, map_per_core
from pipeline.references.geometric import VoOptions, run_variant
from pipeline.variants import subsample

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "geometric_scale.json"
NEVER = 10**9  # a pitch warm-up that never ends: the prior pitch throughout
SETTINGS: dict[str, tuple[dict, dict]] = {  # name: (VoOptions overrides, GroundOptions overrides)
    "fixed pitch, min 15 road points, 50 tracks / 30 inliers": (
        {"min_tracks": 50, "min_inliers": 30}, {"pitch_warmup": NEVER, "min_points": 15}),
    "fixed pitch, min 8 road points, 50 tracks / 30 inliers": (
        {"min_tracks": 50, "min_inliers": 30}, {"pitch_warmup": NEVER}),
    "fixed pitch, min 8 road points": ({}, {"pitch_warmup": NEVER}),
    "pitch measured after 5 planes of 20+ road points": ({}, {"pitch_warmup": 5, "pitch_min_points": 20}),
    "default (pitch measured after 10 planes of 25+ road points)": ({}, {}),
}


def options(base: VoOptions, vo: dict, ground: dict) -> VoOptions:
    return dataclasses.replace(base, **vo, ground=dataclasses.replace(base.ground, **ground))


def evaluate_setting(raw: Path, sequences: list[str], spec, camera_height: float, settings: VoOptions,
                     step: int) -> dict:
    """One setting at one frame step over all `sequences` (the frames a step-k variant keeps, as the
    baseline stage runs them): the pooled KITTI metric and the failures."""
    def run(name: str):
        sequence = open_raw_sequence(spec.layout, raw, name, spec.camera, spec.poses, dataset=spec.name)
        frames = subsample(len(sequence.image_paths), step)
        return name, sequence.poses[frames], run_variant(sequence, frames, camera_height=camera_height,
                                                         options=settings)

    runs = map_per_core(run, sequences)
    pairs = {name: (gt, result.poses) for name, gt, result in runs if not result.failed}
    evaluation = evaluate_sequences(pairs, step=step) if pairs else None
    return {
        "t_err_pct": evaluation.t_err_pct if evaluation else None,
        "r_err_deg_per_m": evaluation.r_err_deg_per_m if evaluation else None,
        "segments": evaluation.segments if evaluation else 0,
        "failed": {name: result.reason for name, _, result in runs if result.failed},
        "scale_fallbacks": sum(result.stats["scale_fallbacks"] for _, _, result in runs),
    }


def cell(row: dict) -> str:
    if row["t_err_pct"] is None:
        return f"fail ({sorted(row['failed'])})"
    failed = sorted(row["failed"]) or "none"
    return f"{row['t_err_pct']:.2f} / {row['r_err_deg_per_m']:.4f} ({row['segments']}) failed {failed}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw", type=Path, default=ROOT / "data" / "raw" / "synthetic")
    parser.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    parser.add_argument("--only", nargs="*", help="settings whose name contains one of these")
    args = parser.parse_args()
    cv2.setNumThreads(1)  # one sequence per core
    params = Params.load(args.params)
    spec = params.datasets["synthetic"]
    base = VoOptions.from_settings(dataclasses.asdict(params.baseline.vo))
    sequences = [*spec.train, *spec.validation]
    rows = json.loads(RESULTS.read_text())["settings"] if args.only and RESULTS.exists() else {}
    print(f"synthetic {', '.join(sequences)} (training + validation), t % / r deg/m, segments, failed runs")
    for name, (vo_over, ground_over) in SETTINGS.items():
        if args.only and not any(part in name for part in args.only):
            continue
        settings = options(base, vo_over, ground_over)
        rows[name] = {f"d{step}": evaluate_setting(args.raw, sequences, spec, params.baseline.camera_height, settings, step)
                      for step in (1, 2)}
        print(f"{name:62s} " + " | ".join(f"{key}: {cell(row)}" for key, row in rows[name].items()), flush=True)
        with atomic_path(RESULTS) as out:  # after each setting (with --only, merged into the earlier rows)
            out.write_text(json.dumps({"sequences": sequences, "raw": str(args.raw), "settings": rows}, indent=1))
    print(f"wrote {RESULTS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
