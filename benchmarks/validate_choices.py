"""Re-check the default profile's training choices on the validation sequence only (never 08-10).

Each choice is one value of the default (quick) profile against its alternative (the paper's, where
the paper fixes it). Every variant trains on the training sequences' flow (the pipeline's stores,
`make run` first) with the seeds given, and is scored on the validation sequence: its KITTI t / r
(d1, 100 m segments) and its last-epoch validation pose loss. Nothing here reads a test sequence.

    .venv/bin/python -m benchmarks.validate_choices [--seeds 0 1] [--arch stvo] [--flow bf]

Prints a table and writes benchmarks/results/validate_choices.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.kitti_metric import evaluate_sequences
from pipeline.frames import FrameStore
from pipeline.geometry import to_homogeneous
from pipeline.io import atomic_path
from pipeline.vo.predict import Predictor
from pipeline.vo.train import train
from stages.train import config as train_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "validate_choices.json"

# choice -> {label: TrainConfig overrides}; the first entry of each is the default profile's value.
CHOICES = {
    "beta": {"1000 (ours)": {"beta": 1000.0}, "20 (paper)": {"beta": 20.0}},
    "lr schedule": {"cosine (ours)": {"lr_schedule": "cosine"}, "constant (paper)": {"lr_schedule": "constant"}},
    "flow scale": {"0.1 (ours)": {"flow_scale": 0.1}, "1/255 (paper)": {"flow_scale": 1 / 255}},
    "network": {"ours": {"network": "ours"}, "published": {"network": "published"}},
    "encoding": {"raw (ours)": {"encoding": "raw"}, "color (paper)": {"encoding": "color"}},
    "epochs": {"3 (ours)": {"epochs": 3}, "6": {"epochs": 6}},
}


def validation_error(checkpoint: Path, store: str, sequence: str, frame_store: Path) -> dict:
    """KITTI t (%), r (deg/m) and segment count of a trained run on the validation sequence's d1 group."""
    with FrameStore(frame_store) as frames:
        gt = to_homogeneous(frames.poses[:])
    estimate = Predictor.load(checkpoint).trajectory(store, f"{sequence}_d1", first_pose=gt[0])
    result = evaluate_sequences({sequence: (gt, estimate)}, fps=10.0)
    return {k: result[k] for k in ("t_err_pct", "r_err_deg_per_m", "segments")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--arch", default="stvo")
    parser.add_argument("--flow", default="bf")
    parser.add_argument("--only", nargs="*", default=list(CHOICES))
    args = parser.parse_args()
    params = Params.load(ROOT / "params.yaml")
    spec = params.train_data
    (validation,) = spec.validation
    store = str(ROOT / experiments.flow_store(spec.name, args.flow, "d1"))
    sources = [(store, f"{s}_d1") for s in spec.train + spec.validation]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for choice in args.only:
            for label, overrides in CHOICES[choice].items():
                per_seed = []
                for seed in args.seeds:
                    base = train_config(params, experiments.Run(args.flow, args.arch, "d1", seed))
                    config = dataclasses.replace(base, **overrides)
                    folder = Path(scratch) / f"{choice}-{label}-{seed}".replace(" ", "_").replace("/", "_")
                    began = time.perf_counter()
                    history = train(sources, folder, config, progress=False, resume=False, checkpoint_seconds=1e9)
                    errors = validation_error(folder / "model.pt", store, validation,
                                              ROOT / experiments.frame_store(spec.name, validation))
                    per_seed.append({**errors, "val_pose": history[-1]["val_pose"],
                                     "seconds": round(time.perf_counter() - began, 1)})
                row = {"choice": choice, "value": label, "seeds": args.seeds, "per_seed": per_seed}
                for key in ("t_err_pct", "r_err_deg_per_m", "val_pose"):
                    values = [s[key] for s in per_seed]
                    row[key] = float(np.mean(values))
                    row[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
                rows.append(row)
                print(f"{choice:12} {label:18} t {row['t_err_pct']:7.2f} ± {row['t_err_pct_std'] or 0:5.2f} %  "
                      f"r {row['r_err_deg_per_m']:.4f}  val pose {row['val_pose']:.4g}  "
                      f"({per_seed[0]['segments']} segments of {validation}, seeds {args.seeds})", flush=True)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"arch": args.arch, "flow": args.flow, "validation": validation,
                                   "train": spec.train, "rows": rows}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
