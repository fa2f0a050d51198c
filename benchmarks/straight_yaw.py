"""Where an estimate turns on the straights: its yaw error on the straight frames, by speed and by sequence.

The report's yaw table gives one number per method for the straights (`driving.yaw_response`: the mean
estimated yaw where the true yaw is under `STRAIGHT_DEG`). This splits it: for each method of the
workspace's report (`make run` or `make study` first; every seed of a run), the mean of ``e_k - g_k``
(estimated minus true yaw, deg per recording frame) over the straight frames of the test drives whose true
step ``s_k`` (m per recording frame) falls in each speed bin, and over each test drive's straight frames.
A lean that grows with speed is forward motion read as a turn; one at the stops is the output a network
gives for no flow. Scored on the test sequences, so it diagnoses, and chooses nothing.

    .venv/bin/python -m benchmarks.straight_yaw [--variant d1]

Prints the tables (mean ± std over seeds) and writes benchmarks/results/straight_yaw.json.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.driving import STOPPED_M, STRAIGHT_DEG, frame_motions, yaw_deg
from pipeline.evaluation.ground_truth import read_trajectories, variant_ground_truth
from pipeline.evaluation.report_table import METHODS
from pipeline.io import atomic_path
from pipeline.variants import VARIANTS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "straight_yaw.json"
SPEED_EDGES_M = (0.0, STOPPED_M, 0.4, 0.8, 1.2, np.inf)  # m per recording frame (10 Hz: 0, 1.8, 14, 29, 43 km/h)


def straight_errors(pairs: dict[str, tuple[np.ndarray, np.ndarray]], step: int) -> dict[str, dict]:
    """{'speed <lo>-<hi> m' or a sequence: {'frames', 'yaw_error_deg'}} over the straight frames of
    (ground truth, estimate) pairs by sequence, per recording frame."""
    true, estimated, steps, names = [], [], [], []
    for sequence, (gt, est) in pairs.items():
        motions = frame_motions(gt)
        true.append(yaw_deg(motions) / step)
        estimated.append(yaw_deg(frame_motions(est)) / step)
        steps.append(np.linalg.norm(motions[:, :3, 3], axis=1) / step)
        names.append(np.full(len(motions), sequence))
    g, e, s, name = (np.concatenate(x) for x in (true, estimated, steps, names))
    straight = np.abs(g) < STRAIGHT_DEG
    groups = {f"speed {lo:g}-{hi:g} m": straight & (s >= lo) & (s < hi)
              for lo, hi in zip(SPEED_EDGES_M, SPEED_EDGES_M[1:])}
    groups |= {f"sequence {sequence}": straight & (name == sequence) for sequence in pairs}
    return {key: {"frames": int(mask.sum()), "yaw_error_deg": float(np.mean(e[mask] - g[mask])) if mask.any() else None}
            for key, mask in groups.items()}


def over_seeds(per_seed: list[dict[str, dict]]) -> dict[str, dict]:
    """{key: {'frames', 'seeds', 'mean', 'std'}} of `straight_errors` results, one per seed: the mean and
    sample std of the seeds' errors where a seed has frames (the frames are the drives', alike for all)."""
    out = {}
    for key, first in per_seed[0].items():
        values = [errors[key]["yaw_error_deg"] for errors in per_seed if errors[key]["yaw_error_deg"] is not None]
        out[key] = {"frames": first["frames"], "seeds": len(values), "mean": float(np.mean(values)) if values else None,
                    "std": float(np.std(values, ddof=1)) if len(values) > 1 else None}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="d1", choices=experiments.TEST_VARIANTS)
    args = parser.parse_args()
    params = Params.load(ROOT / "params.yaml")
    spec, train = params.test_data, params.train
    gt = variant_ground_truth(ROOT / experiments.variant_index(spec.name), spec.test, [args.variant])[args.variant]
    per_seed: dict[str, list[dict]] = defaultdict(list)
    for item in experiments.scored(spec.name, train.flows, train.archs, train.seeds):
        if item.variant == args.variant:
            pairs = read_trajectories(ROOT / item.predictions, gt, args.variant)
            per_seed[item.label].append(straight_errors(pairs, VARIANTS[args.variant].step))
    table = {label: over_seeds(per_seed[label])
             for label in sorted(per_seed, key=lambda m: METHODS.index(m) if m in METHODS else len(METHODS))}
    keys = list(next(iter(table.values())))
    print(f"yaw error on the straight frames (|true yaw| < {STRAIGHT_DEG} deg), {spec.name} {args.variant}, "
          f"deg per frame, mean ± std over seeds {train.seeds}")
    print(f"{'':22}{'frames':>7}" + "".join(f"{label:>22}" for label in table))
    for key in keys:
        cells = [table[label][key] for label in table]
        text = ["–" if c["mean"] is None else f"{c['mean']:+.3f}" + (f" ± {c['std']:.3f}" if c["std"] is not None else "")
                for c in cells]
        print(f"{key:22}{cells[0]['frames']:>7}" + "".join(f"{t:>22}" for t in text))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"dataset": spec.name, "profile": params.profile, "variant": args.variant,
                                   "seeds": train.seeds, "methods": table}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
