"""Stage `evaluate`: the KITTI metric of every prediction on every test variant.

Ground truth is the frame store's poses at the variant's kept frames. Output:
data/evaluation/<dataset>/<method>/<variant>.json, pooled over the test sequences, where <method>
is a run name (bf-lsvo-d1d3, ...) or references/<name>; a failed geometric run gets
{"failed": true, "reason": ...} instead of numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.config import DATA, Params
from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.evaluation.kitti_metric import evaluate_sequences, write_evaluation
from pipeline.frames import FrameStore
from pipeline.geometry import to_homogeneous
from pipeline.io import atomic_path
from pipeline.variants import read_index, select
from stages.common import ARCHS, TESTS, log

REFERENCES = ("geometric", "zero", "constant")
TEST_VARIANTS = ("d1", "d2", "d2blur")


def methods(flows: list[str]) -> dict[str, list[str]]:
    """Prediction folder (relative to data/predictions/<dataset>) -> the test variants it holds."""
    runs = {f"{flow}-{arch}-{training}": TESTS[training] for flow in flows for arch in ARCHS for training in TESTS}
    return {**runs, **{f"references/{name}": list(TEST_VARIANTS) for name in REFERENCES}}


def ground_truth(params: Params) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {sequence: (N, 4, 4) GT poses at the kept frames}} for the test sequences."""
    spec = params.dataset()
    index = select(read_index(spec.variants / "index.json"), ["d1", "d2"], spec.test)
    gt: dict[str, dict[str, np.ndarray]] = {v: {} for v in TEST_VARIANTS}
    for entry in index.values():
        with FrameStore(entry["frame_store"]) as store:
            if not store.attrs.get("has_poses", True):
                raise InputError(f"{store.path}: no ground-truth poses to evaluate against")
            poses = store.poses[entry["frames"]]
        for variant in ([entry["variant"], "d2blur"] if entry["variant"] == "d2" else [entry["variant"]]):
            gt[variant][entry["sequence"]] = to_homogeneous(poses)
    return gt


def run(params: Params) -> None:
    spec = params.dataset()
    mode = params.section("evaluate")["mode"]
    predictions = DATA / "predictions" / spec.name
    status = json.loads((predictions / "references" / "status.json").read_text())
    gt = ground_truth(params)
    fps = float(FrameStore(spec.frame_store(spec.test[0])).attrs["fps"]) if spec.test else 10.0
    flows = params.section("train")["runs"]["flows"]
    with atomic_path(DATA / "evaluation" / spec.name) as out:
        for method, variants in methods(flows).items():
            for variant in variants:
                target = out / method / f"{variant}.json"
                failed = {k: v for k, v in status.items() if k.endswith(f"_{variant}") and v["failed"]}
                if method == "references/geometric" and failed:
                    reasons = "; ".join(f"{k}: {v['reason']}" for k, v in sorted(failed.items()))
                    write_json(target, {"failed": True, "reason": reasons})
                    continue
                pairs = {seq: (poses, read_poses(prediction_file(predictions / method, seq, variant)))
                         for seq, poses in gt[variant].items()}
                step = 2 if variant.startswith("d2") else 1
                evaluation = evaluate_sequences(pairs, mode=mode, fps=fps / step)
                write_evaluation(target, evaluation)
                log.info("%-26s %-7s t %6s %%  r %s deg/m", method, variant, _fmt(evaluation["t_err_pct"], 2),
                         _fmt(evaluation["r_err_deg_per_m"], 4))


def prediction_file(folder: Path, sequence: str, variant: str) -> Path:
    path = folder / f"{sequence}_{variant}.txt"
    if not path.is_file():
        raise InputError(f"{path}: prediction missing (run the predict stage)")
    return path


def write_json(path: Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1) + "\n")


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"
