"""Learning curves on the validation drive: t % against training distance and against optimizer steps.

For each length of the training drives (`synth.frames` frames per training sequence 00-06, so a
training distance), for each epoch count and seed, the pipeline's own `train_d1` stages run in this
workspace (`dvc repro train_d1`: render, prepare, BF flow, train; the DVC run cache restores any
configuration that ran before) with the active profile's settings otherwise, and each network is
scored on the validation sequence 07 (KITTI t / r over its 100..700 m segments). The validation and
test drives keep their own lengths (`synth.sequence_frames`), so 07 is the same drive in every row;
nothing here reads a test sequence. params.yaml is restored at the end (`git checkout params.yaml &&
dvc repro` then restores the workspace from the run cache).

    .venv/bin/python -m benchmarks.learning_curves [--frames 200 640 1950] [--epochs 2 6] [--seeds 0 1]
                                                   [--archs stvo lsvo] [--max-steps 1000]

At 2 and 6 epochs the grid holds two pairs of equal compute: 1.2 km x 6 epochs against 4 km x 2 (about
270 steps of 32 pairs), 4 km x 6 against 12 km x 2 (about 850): distinct data against repeated epochs.

Prints a table and writes benchmarks/results/learning_curves.json.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from benchmarks.validate_choices import validation_error
from pipeline import experiments
from pipeline.config import Params
from pipeline.datasets.synthetic.dataset import sequence_trajectory
from pipeline.io import atomic_path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "learning_curves.json"


def drive_km(sequences: list[str], frames: int, seed: int) -> float:
    """Length (km) of the synthetic drives of `sequences` at `frames` frames each (nothing rendered)."""
    total = 0.0
    for name in sequences:
        positions = np.asarray(sequence_trajectory(name, frames, seed).poses)[:, :3, 3]
        total += float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())
    return total / 1000


def with_values(text: str, frames: int, epochs: int, seeds: list[int], archs: list[str]) -> str:
    """params.yaml text with the training drives' length, the epochs of every network, the seeds and
    networks of the runs, and BF as the only trained flow."""
    data = yaml.safe_load(text)
    data["synth"]["frames"] = frames
    data["train"].update(flows=["bf"], archs=archs, seeds=seeds)
    for arch in archs:
        data["train"][arch]["epochs"] = epochs
    return yaml.safe_dump(data, sort_keys=False)


def repro_train(env: dict) -> float:
    """`dvc repro train_d1` in this workspace; its wall seconds."""
    began = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "dvc", "repro", "train_d1"], cwd=ROOT, env=env,
                            capture_output=True, text=True)
    if result.returncode:
        raise SystemExit(f"dvc repro train_d1 failed:\n{result.stdout[-2000:]}{result.stderr[-2000:]}")
    return time.perf_counter() - began


def log_rows(model_dir: Path) -> list[dict]:
    with open(model_dir / "log.csv") as handle:
        return list(csv.DictReader(handle))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[200, 640, 1950])
    parser.add_argument("--epochs", type=int, nargs="+", default=[2, 6])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--archs", nargs="+", default=["stvo", "lsvo"])
    parser.add_argument("--max-steps", type=int, default=None,
                        help="skip a (frames, epochs) cell whose trainings take more optimizer steps than this")
    args = parser.parse_args()
    params_path = ROOT / "params.yaml"
    original = params_path.read_text()
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "CI": "1", "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    rows = []
    try:
        for frames in args.frames:
            for epochs in args.epochs:
                params_path.write_text(with_values(original, frames, epochs, args.seeds, args.archs))
                params = Params.load(params_path)
                batch = min(params.network(arch).batch_size for arch in args.archs)
                if args.max_steps and epochs * math.ceil(len(params.train_data.train) * (frames - 1) / batch) > args.max_steps:
                    print(f"  skipped: {frames} frames x {epochs} epochs is above {args.max_steps} steps", flush=True)
                    continue
                spec = params.train_data
                (validation,) = spec.validation
                km = drive_km(spec.train, frames, params.synth.seed)
                seconds = repro_train(env)
                store = str(ROOT / experiments.flow_store(spec.name, "bf", "d1"))
                for arch in args.archs:
                    batch = params.network(arch).batch_size
                    for seed in args.seeds:
                        run = experiments.Run("bf", arch, "d1", seed)
                        folder = ROOT / experiments.model_dir(spec.name, run)
                        errors = validation_error(folder / "model.pt", store, validation,
                                                  ROOT / experiments.frame_store(spec.name, validation))
                        log = log_rows(folder)
                        pairs = len(spec.train) * (frames - 1)
                        row = {"frames": frames, "train_km": round(km, 3), "train_pairs": pairs, "arch": arch,
                               "seed": seed, "epochs": epochs, "steps": epochs * math.ceil(pairs / batch), **errors,
                               "val_pose_per_epoch": [float(r["val_pose"]) for r in log],
                               "train_seconds": round(sum(float(r["seconds"]) for r in log), 1)}
                        rows.append(row)
                        print(f"{km:6.2f} km {frames:5d} frames  {arch:5} seed {seed}  {epochs:3d} epochs "
                              f"{row['steps']:6d} steps  t {row['t_err_pct']:6.2f} %  r {row['r_err_deg_per_m']:.4f}  "
                              f"({row['segments']} segments of {validation})  val pose {row['val_pose_per_epoch'][-1]:.4g}  "
                              f"{row['train_seconds']:.0f} s", flush=True)
                print(f"  (dvc repro train_d1: {seconds:.0f} s)", flush=True)
    finally:
        params_path.write_text(original)
    print(f"\nt [%] on {validation}, mean ± sample std over seeds {args.seeds}:")
    for arch in args.archs:
        for frames in args.frames:
            cells = []
            for epochs in args.epochs:
                ts = [r["t_err_pct"] for r in rows if (r["arch"], r["frames"], r["epochs"]) == (arch, frames, epochs)]
                if not ts:
                    continue
                cells.append(f"{epochs} epochs {np.mean(ts):6.2f} ± {np.std(ts, ddof=1) if len(ts) > 1 else 0:5.2f}")
            km = next(r["train_km"] for r in rows if r["frames"] == frames)
            print(f"  {arch:5} {km:6.2f} km  " + "   ".join(cells))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"validation": validation, "train": spec.train, "profile": params.profile,
                                   "rows": rows}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
