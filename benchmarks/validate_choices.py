"""Re-check the default profile's choices on the validation sequence only (never 08-10).

Each choice is one value of the workspace's profile (params.yaml's: quick, or study after `make
study`, whose epochs the trainings then take) against its alternatives (the paper's, where the paper
fixes it). A training choice trains on the training sequences' flow (the pipeline's stores,
`make run` first) with the seeds given, and is scored on the validation sequence: its KITTI t / r
(d1, 100 m segments) and its last-epoch validation pose loss. A FlowNet recipe choice pretrains
FlowNet on the training sequences (as the `flownet_pretrain` stage) and is scored by its end-point
error against the validation sequence's exact flow, on its d1 and d3 pairs at the dataset's
resolution (what the flow stage stores). Nothing here reads a test sequence.

    .venv/bin/python -m benchmarks.validate_choices [--seeds 0 1] [--arch stvo] [--flow bf] [--only CHOICE ...]

`lambda` (the reconstruction weight) is LS-VO's: `--arch lsvo`. A configuration two choices share (the
default) is trained once per seed.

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

from benchmarks.straight_yaw import over_seeds, straight_errors
from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.driving import yaw_response
from pipeline.evaluation.kitti_metric import evaluate_sequences
from pipeline.frames import FrameStore
from pipeline.geometry import to_homogeneous
from pipeline.io import atomic_path
from pipeline.vo.predict import Predictor
from pipeline.vo.train import train
from stages.train import config as train_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "validate_choices.json"

# choice -> {label: TrainConfig overrides}; the first entry of each is the default profile's value (mirror:
# on BF flow).
CHOICES = {
    "beta": {"1000 (ours)": {"beta": 1000.0}, "20 (paper)": {"beta": 20.0}, "3000": {"beta": 3000.0}},
    "lr schedule": {"cosine (ours)": {"lr_schedule": "cosine"}, "constant (paper)": {"lr_schedule": "constant"}},
    "flow scale": {"1/255 (ours, the paper's)": {"flow_scale": 1 / 255}, "0.1": {"flow_scale": 0.1}},
    # LS-VO only: the weight of the flow reconstruction term (total = pose + lambda * flow)
    "lambda": {"1 (ours, the paper's)": {"flow_weight": 1.0}, "0.1": {"flow_weight": 0.1}, "10": {"flow_weight": 10.0}},
    "network": {"ours": {"network": "ours"}, "published": {"network": "published"}},
    "encoding": {"raw (ours)": {"encoding": "raw"}, "color (paper)": {"encoding": "color"}},
    "epochs": {"2 (ours)": {"epochs": 2}, "4": {"epochs": 4}},
    # the loader shuffles pairs within windows of buffer_chunks stored chunks (64 pairs each); None: the whole set
    "shuffle window": {"whole training set (ours)": {"buffer_chunks": None}, "4 chunks": {"buffer_chunks": 4}},
    # per flow in params.yaml (train.mirror): off for BF flow, on for FlowNet flow (the paper: off)
    "mirror": {"off (the paper's; ours on BF)": {"mirror": False}, "on (ours on FlowNet)": {"mirror": True}},
    # the choices that validation 07 preferred one at a time for ST-VO with two seeds (README), together
    "combined": {"ours": {},
                 "constant lr, flow scale 0.1": {"lr_schedule": "constant", "flow_scale": 0.1}},
    # the loader's window and mirroring together: today's defaults against the earlier ones
    "both": {"whole set, no mirror (ours on BF)": {"buffer_chunks": None, "mirror": False},
             "4 chunks, mirror (earlier)": {"buffer_chunks": 4, "mirror": True}},
}
# FlowNet recipe choice -> {label: FlowNetPretrain overrides}; the first entry is the default profile's value.
FLOWNET_CHOICES = {
    "flownet data": {"driving world only (ours)": {"driving_fraction": 1.0},
                     "3/4 driving, 1/4 chairs": {"driving_fraction": 0.75}},
    "flownet lr schedule": {"cosine (ours)": {"lr_schedule": "cosine"}, "constant": {"lr_schedule": "constant"}},
    "flownet steps": {"600 (quick)": {"steps": 600}, "1200 (study)": {"steps": 1200}},
    "flownet lr": {"1e-3 (ours)": {"lr": 0.001}, "2e-3": {"lr": 0.002}},
}


def validation_error(checkpoint: Path, store: str, sequence: str, frame_store: Path, step: int = 1) -> dict:
    """KITTI t (%), r (deg/m) and segment count of a trained run on the validation sequence's d<step> group,
    with its yaw response (`driving.yaw_response`): the mean estimated yaw on the straight frames (a turn
    habit shows there), the slope over the turning ones, and the straights' yaw error by speed
    (`straight_yaw.straight_errors`: forward motion read as a turn grows with speed)."""
    with FrameStore(frame_store) as frames:
        gt = to_homogeneous(frames.poses[::step])
    estimate = Predictor.load(checkpoint).trajectory(store, f"{sequence}_d{step}", first_pose=gt[0])
    result = evaluate_sequences({sequence: (gt, estimate)}, fps=10.0, step=step)
    yaw = yaw_response([(gt, estimate)], step=step)
    by_speed = {key: value for key, value in straight_errors({sequence: (gt, estimate)}, step).items()
                if key.startswith("speed")}
    return {"t_err_pct": result.t_err_pct, "r_err_deg_per_m": result.r_err_deg_per_m, "segments": result.segments,
            "straight_yaw_deg": yaw.straight_yaw_deg, "yaw_slope": yaw.slope, "straight_yaw_error_by_speed": by_speed}


def phase_rows(params: Params, flow: str, arch: str, seeds: list[int], scratch: Path) -> list[dict]:
    """d3's phases (`train.phases`) on the paper's second experiment, validation only: the d1 + d3 training
    with d3 from frame 0 (first) or from each of frames 0, 1, 2 (all), scored on the validation sequence's
    d2 (its d2 and d3 phase groups computed here into scratch stores, as the flow stage would)."""
    from pipeline.flowstore import compute_store
    from pipeline.variants import build_index, group_name

    spec = params.train_data
    (validation,) = spec.validation
    frame_stores = {s: ROOT / experiments.frame_store(spec.name, s) for s in spec.train + spec.validation}
    stores = {}
    for variant, index in (("d3", build_index(frame_stores, {"d3": list(frame_stores)}, {"d3": list(frame_stores)})),
                           ("d2", build_index(frame_stores, {"d2": [validation]}))):
        stores[variant] = str(scratch / f"{variant}.zarr")
        compute_store(stores[variant], index, flow, params.flow.method_params(flow), chunk_size=params.flow.chunk,
                      dtype=params.flow.dtype, progress=False, size=(spec.height, spec.width))
    d1 = str(ROOT / experiments.flow_store(spec.name, flow, "d1"))
    rows = []
    for every in (False, True):
        label = "all (0, 1, 2)" if every else "first (0, the paper's)"
        per_seed = []
        for seed in seeds:
            sources = [(d1, f"{s}_d1") for s in frame_stores] + [
                (stores["d3"], group_name(s, "d3", phase)) for s in frame_stores for phase in (range(3) if every else [0])]
            config = train_config(params, experiments.Run(flow, arch, "d1d3", seed))
            folder = scratch / f"phases-{every}-{seed}"
            began = time.perf_counter()
            history = train(sources, folder, config, progress=False, resume=False, checkpoint_seconds=1e9)
            errors = validation_error(folder / "model.pt", stores["d2"], validation, frame_stores[validation], step=2)
            per_seed.append({**errors, "val_pose": history[-1]["val_pose"], "seconds": round(time.perf_counter() - began, 1)})
        rows.append(summary_row("d3 phases (d1 + d3, scored on d2)", label, seeds, per_seed))
    return rows


def summary_row(choice: str, label: str, seeds: list[int], per_seed: list[dict]) -> dict:
    """One table row: the per-seed results and their mean and sample std; printed."""
    row = {"choice": choice, "value": label, "seeds": seeds, "per_seed": per_seed}
    for key in ("t_err_pct", "r_err_deg_per_m", "val_pose", "straight_yaw_deg", "yaw_slope"):
        values = [s[key] for s in per_seed]
        row[key] = float(np.mean(values))
        row[f"{key}_std"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
    row["straight_yaw_error_by_speed"] = over_seeds([s["straight_yaw_error_by_speed"] for s in per_seed])
    by_speed = ", ".join(f"{key.removeprefix('speed ')} {v['mean']:+.3f}"
                         for key, v in row["straight_yaw_error_by_speed"].items() if v["mean"] is not None)
    per_seed_t = ", ".join(f"{x['t_err_pct']:.2f}" for x in per_seed)
    print(f"{choice:12} {label:18} t {row['t_err_pct']:7.2f} ± {row['t_err_pct_std'] or 0:5.2f} %  "
          f"r {row['r_err_deg_per_m']:.4f}  val pose {row['val_pose']:.4g}  straight yaw "
          f"{row['straight_yaw_deg']:+.3f} ± {row['straight_yaw_deg_std'] or 0:.3f} deg, slope {row['yaw_slope']:.2f}  "
          f"({per_seed[0]['segments']} segments, seeds {seeds}; t per seed {per_seed_t}); straight yaw error by speed "
          f"(m a frame): {by_speed}", flush=True)
    return row


def flownet_validation_epe(checkpoint: Path, params: Params, sequence: str) -> dict:
    """Mean end-point error (px, valid pixels) of a FlowNet checkpoint on `sequence`'s step-1 and step-3
    pairs against their exact flow, at the dataset's resolution, as the flow stage computes it."""
    from benchmarks.bench_flow import endpoint_error
    from pipeline.datasets.synthetic import sequence_gt_flow
    from pipeline.flow import compute_flow

    spec = params.train_data
    out = {}
    with FrameStore(ROOT / experiments.frame_store(spec.name, sequence)) as frames:
        images = frames.read(list(range(len(frames))))
    for step in (1, 3):
        pairs = [(i, i + step) for i in range(0, len(images) - step, step)]
        flow = compute_flow(images[[i for i, _ in pairs]], images[[j for _, j in pairs]], "flownet",
                            checkpoint=checkpoint, input_hw=tuple(params.flow.settings["flownet"].input_hw), batch_size=16)
        truths, valids = zip(*(sequence_gt_flow(ROOT / experiments.raw_dir(spec.name), sequence, i, j, spec.width,
                                                spec.height) for i, j in pairs))
        out[f"epe_step{step}"] = endpoint_error(flow, np.stack(truths), np.stack(valids))
        out[f"pairs_step{step}"] = len(pairs)
    return out


def flownet_rows(params: Params, choices: list[str], scratch: Path) -> list[dict]:
    """One row per FlowNet recipe value: pretrained by the stage's recipe with the override, scored on validation."""
    from stages.flownet import pretrain_on_world

    spec = params.train_data
    (validation,) = spec.validation
    rows, scored = [], {}  # scored: settings -> row (the default recipe is every choice's first value)
    for choice in choices:
        for label, overrides in FLOWNET_CHOICES[choice].items():
            settings = dataclasses.replace(params.flownet, weights="pretrain", **overrides)
            if settings not in scored:
                out = scratch / f"flownet-{len(scored)}.pt"
                began = time.perf_counter()
                pretrain_on_world(settings, params.spec("synthetic"), out, progress=False)
                scored[settings] = {**flownet_validation_epe(out, params, validation),
                                    "seconds": round(time.perf_counter() - began, 1)}
            row = {"choice": choice, "value": label, **scored[settings]}
            rows.append(row)
            print(f"{choice:20} {label:26} EPE on {validation}: d1 {row['epe_step1']:.3f} px "
                  f"({row['pairs_step1']} pairs), d3 {row['epe_step3']:.3f} px ({row['pairs_step3']} pairs)", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--arch", default="stvo")
    parser.add_argument("--flow", default="bf")
    parser.add_argument("--only", nargs="*", choices=[*CHOICES, *FLOWNET_CHOICES, "d3 phases"],
                        help="default: every choice (lambda with --arch lsvo only)")
    args = parser.parse_args()
    if args.only is None:
        args.only = [c for c in [*CHOICES, *FLOWNET_CHOICES, "d3 phases"] if c != "lambda" or args.arch == "lsvo"]
    params = Params.load(ROOT / "params.yaml")
    spec = params.train_data
    (validation,) = spec.validation
    store = str(ROOT / experiments.flow_store(spec.name, args.flow, "d1"))
    sources = [(store, f"{s}_d1") for s in spec.train + spec.validation]
    if "lambda" in args.only and args.arch != "lsvo":
        parser.error("lambda weighs LS-VO's reconstruction: give --arch lsvo")
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        flownet = flownet_rows(params, [c for c in args.only if c in FLOWNET_CHOICES], Path(scratch))
        scored: dict = {}  # config -> its seed's result (the default is every choice's first value: trained once)
        for choice in (c for c in args.only if c in CHOICES):
            for label, overrides in CHOICES[choice].items():
                per_seed = []
                for seed in args.seeds:
                    base = train_config(params, experiments.Run(args.flow, args.arch, "d1", seed))
                    config = dataclasses.replace(base, **overrides)
                    if config not in scored:
                        folder = Path(scratch) / f"run-{len(scored)}"
                        began = time.perf_counter()
                        history = train(sources, folder, config, progress=False, resume=False, checkpoint_seconds=1e9)
                        errors = validation_error(folder / "model.pt", store, validation,
                                                  ROOT / experiments.frame_store(spec.name, validation))
                        scored[config] = {**errors, "val_pose": history[-1]["val_pose"],
                                          "seconds": round(time.perf_counter() - began, 1)}
                    per_seed.append(scored[config])
                rows.append(summary_row(choice, label, args.seeds, per_seed))
        if "d3 phases" in args.only:
            rows += phase_rows(params, args.flow, args.arch, args.seeds, Path(scratch))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(RESULTS) as tmp:
        tmp.write_text(json.dumps({"arch": args.arch, "flow": args.flow, "validation": validation,
                                   "train": spec.train, "rows": rows, "flownet_rows": flownet}, indent=1) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
