"""Why networks trained on mirrored pairs lean left: the flow method's asymmetry, and mirroring by frames.

`train.mirror` mirrors half the training pairs by their stored flow (`pipeline.vo.loader.mirror_pairs`:
the field flipped along x, u negated, the target by `geometry.mirror_target`). Two explanations of the
left lean it gives on validation 07 are measured here, on the workspace's BF d1 store (`make run` first):

1. the flow method is not mirror-symmetric, so a mirrored pair carries the method's errors mirrored:
   asymmetry u = mean over pixels and pairs of (F(I1, I2) - mirror(F(mirror I1, mirror I2)))_u / 2 (px) on
   evenly spaced d1 pairs of the training drives 00-06, with its yaw equivalent atan(u / fx);
2. if it were that, mirroring by frames (BF run on the mirrored frames, a scratch store) would not lean:
   ST-VO (or --arch) trained on 00-06 with half the pairs, drawn anew every read, taken from the mirrored
   frames' flow with the mirrored target, scored on validation 07 as `validate_choices` scores (t, r, the
   mean yaw on the straight frames), beside mirroring off and mirroring by flow.

    .venv/bin/python -m benchmarks.mirror_lean [--arch stvo] [--seeds 0 1 2 3 4] [--pairs 20]

Prints both tables and writes benchmarks/results/mirror_lean.json. Nothing here reads a test sequence.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

from benchmarks.validate_choices import summary_row, validation_error
from pipeline import experiments, geometry
from pipeline.config import Params
from pipeline.evaluation.driving import yaw_response
from pipeline.flow import compute_flow
from pipeline.flowstore import compute_store
from pipeline.frames import FrameStore
from pipeline.io import atomic_path
from pipeline.variants import build_index
from pipeline.vo import train as training
from pipeline.vo.loader import mirror_pairs, open_sources
from stages.train import config as train_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "mirror_lean.json"


def mirrored_frames_flow(first: np.ndarray, second: np.ndarray, method: str, **settings) -> np.ndarray:
    """(B, 2, H, W) flow of the left-right mirrored frames, in the mirrored camera (a mirrored pair's flow)."""
    return compute_flow(np.ascontiguousarray(first[:, :, ::-1]), np.ascontiguousarray(second[:, :, ::-1]),
                        method, **settings)


def asymmetry(params: Params, sequences: list[str], pairs: int) -> dict:
    """Figure 1 of the module docstring for BF over `pairs` pairs of each sequence."""
    settings = params.flow.method_params("bf")
    per_sequence, fx = [], []
    for name in sequences:
        with FrameStore(ROOT / experiments.frame_store(params.train_data.name, name)) as frames:
            first = np.linspace(0, len(frames) - 2, pairs).round().astype(int)
            one, two = frames.read(first), frames.read(first + 1)
            fx.append(float(frames.K[0, 0]))
        direct = compute_flow(one, two, "bf", **settings)
        flipped = mirrored_frames_flow(one, two, "bf", **settings)
        back = mirror_pairs(flipped, np.zeros((len(flipped), 6)), np.ones(len(flipped), bool))[0]
        per_sequence.append(float((direct - back)[:, 0].mean() / 2))
    u = float(np.mean(per_sequence))
    return {"u_px": u, "yaw_deg": float(np.degrees(np.arctan(u / np.mean(fx)))), "u_px_per_sequence": per_sequence,
            "pairs": pairs * len(sequences)}


class FrameMirrored:
    """A training group read with half its pairs (drawn anew each read) from the mirrored frames' flow."""

    def __init__(self, group, mirrored, rng: np.random.Generator):
        self.group, self.mirrored, self.rng = group, mirrored, rng

    def __getattr__(self, name: str):
        return getattr(self.group, name)

    def __len__(self) -> int:
        return len(self.group)

    def read(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        flow, pose_rel = self.group.read(start, stop)
        pick = self.rng.random(len(flow)) < 0.5
        flow[pick] = self.mirrored.read(start, stop)[0][pick]
        pose_rel[pick] = geometry.mirror_target(pose_rel[pick])
        return flow, pose_rel


def training_rows(params: Params, arch: str, seeds: list[int], scratch: Path) -> list[dict]:
    """Figure 2: mirroring off, by flow and by frames, `seeds` each, scored on the validation drive."""
    spec = params.train_data
    (validation,) = spec.validation
    store = str(ROOT / experiments.flow_store(spec.name, "bf", "d1"))
    sources = [(store, f"{s}_d1") for s in spec.train + spec.validation]
    frame_stores = {s: ROOT / experiments.frame_store(spec.name, s) for s in spec.train}
    mirrored_store = str(scratch / "mirrored-frames.zarr")
    compute_store(mirrored_store, build_index(frame_stores, {"d1": list(frame_stores)}), "bf",
                  params.flow.method_params("bf"), chunk_size=params.flow.chunk, dtype=params.flow.dtype,
                  progress=False, size=(spec.height, spec.width), flow_fn=mirrored_frames_flow)

    def by_frames(seed: int):
        """open_sources for train(): the training groups wrapped in FrameMirrored, validation as it is."""
        rng = np.random.default_rng([seed, 7])

        def opened(pairs, need_targets=True):
            groups = open_sources(pairs, need_targets)
            return [FrameMirrored(g, open_sources([(mirrored_store, name)])[0], rng)
                    if name.split("_")[0] in frame_stores else g for (_, name), g in zip(pairs, groups)]
        return opened

    rows = []
    for label, mirror, frames in (("off", False, False), ("by flow", True, False), ("by frames", False, True)):
        per_seed = []
        for seed in seeds:
            config = dataclasses.replace(train_config(params, experiments.Run("bf", arch, "d1", seed)), mirror=mirror)
            folder = scratch / f"{label}-{seed}"
            began = time.perf_counter()
            with mock.patch.object(training, "open_sources", by_frames(seed) if frames else open_sources):
                history = training.train(sources, folder, config, progress=False, resume=False, checkpoint_seconds=1e9)
            errors = validation_error(folder / "model.pt", store, validation, ROOT / experiments.frame_store(spec.name, validation))
            per_seed.append({**errors, "val_pose": history[-1]["val_pose"], "seconds": round(time.perf_counter() - began, 1)})
        rows.append(summary_row("mirror", label, seeds, per_seed))
    return rows


def true_straight_yaw(poses: np.ndarray) -> float:
    """The true mean yaw (deg a frame) over the straight frames of a drive: `yaw_response` of the truth."""
    gt = geometry.to_homogeneous(poses)
    return yaw_response([(gt, gt)]).straight_yaw_deg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arch", default="stvo")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--pairs", type=int, default=20, help="BF pairs a training drive for the asymmetry")
    args = parser.parse_args()
    params = Params.load(ROOT / "params.yaml")
    spec = params.train_data
    flow = asymmetry(params, spec.train, args.pairs)
    print(f"BF asymmetry on {flow['pairs']} training pairs: u {flow['u_px']:+.4f} px, yaw equivalent "
          f"{flow['yaw_deg']:+.4f} deg a frame (per drive {', '.join(f'{u:+.3f}' for u in flow['u_px_per_sequence'])})")
    with tempfile.TemporaryDirectory() as scratch:
        rows = training_rows(params, args.arch, args.seeds, Path(scratch))
    (validation,) = spec.validation
    with FrameStore(ROOT / experiments.frame_store(spec.name, validation)) as frames:
        true = true_straight_yaw(frames.poses)
    print(f"the truth's mean yaw on {validation}'s straight frames: {true:+.3f} deg a frame")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"arch": args.arch, "validation": validation, "train": spec.train,
                                   "bf_asymmetry": flow, "truth_straight_yaw_deg": true, "rows": rows}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
