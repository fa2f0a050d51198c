"""Does the synthetic world drive like KITTI? Its drives' frame-to-frame motion beside KITTI's ground truth.

For the profile of params.yaml (or --profile), the synthetic world's training, validation and test
drives (`sequence_trajectory`: the poses `lsvo data` renders, nothing rendered here) against real KITTI
ground truth (`../shared/reference/kitti_trajectories` 00, 09, 10: 6.3 km), on every figure of
`pipeline.evaluation.driving` and against the range the world should meet (`driving.TARGETS`;
a dash where none is set). A synthetic cell is marked `*` where it falls outside that range.

    .venv/bin/python -m benchmarks.world_motion [--profile study] [--kitti PATH]

Prints the table and writes benchmarks/results/world_motion.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "world_motion.json"
KITTI = ROOT.parent / "shared" / "reference" / "kitti_trajectories"
KITTI_SEQUENCES = ("00", "09", "10")


def world_columns(params_path: Path, profile: str | None) -> dict[str, dict[str, float]]:
    """{'synthetic train 00-06': figures, ...} of the profile's synthetic world."""
    import yaml

    from pipeline.config import Params
    from pipeline.datasets.kitti import FPS
    from pipeline.datasets.synthetic.dataset import sequence_trajectory
    from pipeline.evaluation.driving import driving_figures

    if profile:  # the same file with another profile (the study profile's seeds as `make study` sets them)
        data = yaml.safe_load(params_path.read_text())
        data["profile"] = profile
        data["train"]["seeds"] = [0, 1, 2] if profile == "study" else data["train"]["seeds"]
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "params.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
            params = Params.load(Path(tmp) / "params.yaml")
    else:
        params = Params.load(params_path)
    spec, synth = params.datasets["synthetic"], params.synth
    splits = {"train": spec.train, "validation": spec.validation, "test": spec.test}
    columns, mirrored = {}, synth.mirrored(spec.train)
    for split, names in splits.items():
        if names:
            drives = [sequence_trajectory(n, synth.frames_of(n), synth.seed, n in mirrored).poses for n in names]
            columns[f"synthetic {split} {names[0]}-{names[-1]}"] = driving_figures(drives, FPS)
    return columns


def kitti_column(root: Path) -> dict[str, dict[str, float]]:
    """KITTI ground truth's figures, or nothing where the reference folder is absent."""
    from pipeline.datasets.kitti import read_poses
    from pipeline.evaluation.driving import driving_figures

    files = [root / f"{name}_gt.txt" for name in KITTI_SEQUENCES]
    if not all(f.is_file() for f in files):
        return {}
    return {f"KITTI {'+'.join(KITTI_SEQUENCES)} (ground truth)": driving_figures([read_poses(f) for f in files])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=ROOT / "params.yaml")
    parser.add_argument("--profile", help="another profile of params.yaml (default: its own)")
    parser.add_argument("--kitti", type=Path, default=KITTI, help="folder of KITTI NN_gt.txt pose files")
    args = parser.parse_args()
    from pipeline.evaluation.driving import FIGURES, TARGETS, meets, target_text

    columns = {**kitti_column(args.kitti), **world_columns(args.params, args.profile)}
    names = list(columns)
    print(f"{'figure':<24}" + "".join(f"{n:>30}" for n in names) + f"{'target':>18}")
    for figure in FIGURES:
        target = target_text(figure)
        cells = []
        for name in names:
            value = columns[name][figure]
            mark = "" if name.startswith("KITTI") or meets(figure, value) else " *"
            cells.append(f"{value:.3f}{mark}".rjust(30))
        print(f"{figure:<24}" + "".join(cells) + f"{target:>18}")
    misses = {name: [f for f in TARGETS if not meets(f, columns[name][f])] for name in names if not name.startswith("KITTI")}
    for name, missed in misses.items():
        print(f"{name}: {len(TARGETS) - len(missed)} of {len(TARGETS)} targets met" + (f"; misses {', '.join(missed)}" if missed else ""))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from pipeline.io import atomic_path

    with atomic_path(RESULTS) as out:
        out.write_text(json.dumps({"columns": columns, "targets": TARGETS, "misses": misses}, indent=1) + "\n")


if __name__ == "__main__":
    main()
