"""Does the synthetic world look and flow like KITTI? Image statistics and flow errors beside real frames.

Reads a workspace where `dvc repro` has run with kitti-mini built too (`dataset: kitti-mini`,
`build.datasets: [synthetic, kitti-mini]`; the README's kitti-mini section): its raw frames, frame stores
and d1 flow stores. Prints two tables (formulas: `pipeline.evaluation.scene_realism`):

1. image figures of the synthetic training (00-06), validation (07) and test (08-10) frames and of the
   real kitti-mini frames, every image resized to one width (--width, area filter) first;
2. per flow method, on the synthetic test drives: end-point error against the exact flow, Sampson
   distance to the true epipolar geometry and photometric error, and the same two on kitti-mini, where
   no flow ground truth exists; the exact flow's own Sampson and photometric errors give the floor.

    .venv/bin/python -m benchmarks.scene_realism [--workspace .] [--pairs 40] [--out PATH]

Writes benchmarks/results/scene_realism.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "scene_realism.json"
SPLITS = {"synthetic train": ("synthetic", ("00", "01", "02", "03", "04", "05", "06")),
          "synthetic validation": ("synthetic", ("07",)), "synthetic test": ("synthetic", ("08", "09", "10")),
          "kitti-mini (real)": ("kitti-mini", ("00",))}
FLOW_SPLITS = ("synthetic test", "kitti-mini (real)")
METHODS = ("bf", "flownet")


def split_images(dataset: str, sequences: tuple[str, ...], every: int) -> list[Path]:
    from pipeline import experiments
    from pipeline.datasets.kitti import open_sequence

    paths: list[Path] = []
    for name in sequences:
        paths += open_sequence(experiments.raw_dir(dataset), name).image_paths[::every]
    return paths


def image_table(width: int, every: int) -> dict[str, dict[str, float]]:
    import cv2

    from pipeline.datasets.sequence import read_image
    from pipeline.evaluation.scene_realism import IMAGE_FIGURES, image_figures

    table = {}
    for label, (dataset, sequences) in SPLITS.items():
        rows = []
        for path in split_images(dataset, sequences, every):
            image = read_image(path, color=False)[..., 0]
            height = round(image.shape[0] * width / image.shape[1])
            rows.append(image_figures(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)))
        table[label] = {name: float(np.mean([r[name] for r in rows])) for name in IMAGE_FIGURES} | {"images": len(rows)}
    return table


def flow_rows(dataset: str, sequences: tuple[str, ...], method: str, pairs: int) -> dict[str, float] | None:
    """Mean errors of `method`'s d1 flow over `pairs` evenly spaced pairs a sequence; None without its store."""
    import h5py

    from pipeline import experiments
    from pipeline.datasets.synthetic import sequence_gt_flow
    from pipeline.evaluation.scene_realism import endpoint_error, photometric_error, sampson_error
    from pipeline.flowstore import open_flow_group
    from pipeline.geometry import invert

    store = experiments.flow_store(dataset, method, "d1")
    if not store.exists():
        return None
    errors: dict[str, list[float]] = {"epe": [], "sampson": [], "photometric": [], "exact sampson": [],
                                      "exact photometric": []}
    for name in sequences:
        group = open_flow_group(str(store), f"{name}_d1")
        with h5py.File(experiments.frame_store(dataset, name), "r") as h5:
            images, poses, K = h5["images"], h5["poses"][()], h5["K"][()]
            for k in np.linspace(0, len(group) - 1, pairs).round().astype(int):
                flow = group.read(int(k), int(k) + 1)[0][0]
                i, j = (int(x) for x in group.pairs[k])
                first, second = images[i], images[j]
                relative = invert(np.vstack([poses[i], [0, 0, 0, 1]])) @ np.vstack([poses[j], [0, 0, 0, 1]])
                errors["photometric"].append(photometric_error(first, second, flow))
                sampson = sampson_error(flow, K, relative)
                if sampson is not None:
                    errors["sampson"].append(sampson)
                if dataset == "synthetic":
                    h, w = flow.shape[1:]
                    truth, valid = sequence_gt_flow(experiments.raw_dir(dataset), name, i, j, w, h)
                    errors["epe"].append(endpoint_error(flow, truth, valid))
                    exact = np.where(valid[None], truth, 0.0)
                    errors["exact photometric"].append(photometric_error(first, second, exact, valid))
                    exact_sampson = sampson_error(exact, K, relative, valid)
                    if exact_sampson is not None:
                        errors["exact sampson"].append(exact_sampson)
    return {key: float(np.mean(values)) for key, values in errors.items() if values} | {
        "pairs": pairs * len(sequences), "epipolar pairs": len(errors["sampson"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workspace", type=Path, default=ROOT, help="a workspace where dvc repro has run")
    parser.add_argument("--pairs", type=int, default=40, help="flow pairs a sequence")
    parser.add_argument("--every", type=int, default=10, help="every n-th frame for the image figures")
    parser.add_argument("--width", type=int, default=372, help="the width every image is resized to")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    out = args.out.resolve()
    os.chdir(args.workspace)  # the pipeline's data paths are relative to the project root
    from pipeline.evaluation.scene_realism import IMAGE_FIGURES

    images = image_table(args.width, args.every)
    print(f"image figures at {args.width} px wide (every {args.every}th frame)")
    print(f"{'split':<22}{'images':>8}" + "".join(f"{n:>15}" for n in IMAGE_FIGURES))
    for label, row in images.items():
        print(f"{label:<22}{row['images']:>8}" + "".join(f"{row[n]:>15.2f}" for n in IMAGE_FIGURES))
    flows = {}
    for method in METHODS:
        for label in FLOW_SPLITS:
            row = flow_rows(*SPLITS[label], method, args.pairs)
            if row is not None:
                flows[f"{method} on {label}"] = row
    keys = ("epe", "sampson", "photometric", "exact sampson", "exact photometric")
    print(f"\nd1 flow, {args.pairs} pairs a sequence (pixels at the store's size; photometric in grey levels)")
    print(f"{'method on split':<32}{'pairs':>7}" + "".join(f"{k:>19}" for k in keys))
    for label, row in flows.items():
        print(f"{label:<32}{row['pairs']:>7}" + "".join(f"{row[k]:>19.3f}" if k in row else f"{'-':>19}" for k in keys))
    from pipeline.io import atomic_path

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps({"workspace": str(args.workspace.resolve()), "width": args.width,
                                   "images": images, "flow": flows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
