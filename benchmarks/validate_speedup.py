"""A speed change keeps its results: the same trainings on this code and on a baseline checkout, scored on validation.

A change made for speed alone (a faster convolution, a memory format) may move float32 rounding but
must not move what a network learns. Both codes train the default profile's run (`--arch`, `--flow`,
d1) with each seed on the training sequences of a `make run` workspace's stores (`--data`), each in a
fresh process importing its own code, and are scored on the validation sequence only (never
08-10): KITTI t / r over its 100..800 m segments and the last-epoch validation pose loss, mean and
spread over the seeds. The change is kept when this code's means lie within the baseline's seed
spread. Wall time per training rides along (the two codes alternate, so they share the host's state).

    .venv/bin/python -m benchmarks.validate_speedup --baseline /tmp/base --data /tmp/run [--seeds 0 1 2]

Prints a table and writes benchmarks/results/validate_speedup.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "validate_speedup.json"
KEYS = ("t_err_pct", "r_err_deg_per_m", "val_pose", "seconds")


def worker(data: Path, arch: str, flow: str, seed: int) -> dict:
    """Train one run with the code first on PYTHONPATH on `data`'s stores; score it on validation."""
    import pipeline
    from benchmarks.validate_choices import validation_error
    from pipeline import experiments
    from pipeline.config import Params
    from pipeline.vo.train import train
    from stages.train import config as train_config

    params = Params.load(data / "params.yaml")
    spec = params.train_data
    (validation,) = spec.validation
    store = str(data / experiments.flow_store(spec.name, flow, "d1"))
    sources = [(store, f"{s}_d1") for s in spec.train + spec.validation]
    with tempfile.TemporaryDirectory() as scratch:
        began = time.perf_counter()
        history = train(sources, scratch, train_config(params, experiments.Run(flow, arch, "d1", seed)),
                        progress=False, resume=False, checkpoint_seconds=1e9)
        seconds = time.perf_counter() - began
        errors = validation_error(Path(scratch) / "model.pt", store, validation,
                                  data / experiments.frame_store(spec.name, validation))
    return {"code": str(Path(pipeline.__file__).resolve().parents[1]), "seed": seed, "validation": validation,
            **errors, "val_pose": history[-1]["val_pose"], "seconds": round(seconds, 1), "epochs": len(history)}


def measure(code: Path, data: Path, arch: str, flow: str, seed: int) -> dict:
    """`worker` in a fresh process importing the pipeline from `code`."""
    from benchmarks.bench_roofline import run_with_code

    args = [str(Path(__file__).resolve()), "--worker", "--data", str(data), "--arch", arch, "--flow", flow,
            "--seeds", str(seed)]
    return run_with_code(code, args, f"{arch} {flow} seed {seed}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="a checkout of the code before the change")
    parser.add_argument("--data", type=Path, default=ROOT, help="a workspace after `make run` (its stores, params.yaml)")
    parser.add_argument("--arch", default="lsvo")
    parser.add_argument("--flow", default="bf")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    data = args.data.resolve()
    if args.worker:
        print(json.dumps(worker(data, args.arch, args.flow, args.seeds[0])))
        return
    if args.baseline is None:
        parser.error("--baseline is required")
    codes = {"baseline": args.baseline.resolve(), "this": ROOT}
    runs: dict[str, list[dict]] = {name: [] for name in codes}
    for seed in args.seeds:
        for name, code in codes.items():
            run = measure(code, data, args.arch, args.flow, seed)
            runs[name].append(run)
            print(f"{name:8} seed {seed}: t {run['t_err_pct']:.2f} %  r {run['r_err_deg_per_m']:.4f} deg/m  "
                  f"val pose {run['val_pose']:.4g}  {run['seconds']:.0f} s", flush=True)
    summary = {name: {key: {"mean": float(np.mean([r[key] for r in rs])),
                            "std": float(np.std([r[key] for r in rs], ddof=1)) if len(rs) > 1 else None}
                      for key in KEYS} for name, rs in runs.items()}
    validation, segments = runs["this"][0]["validation"], runs["this"][0]["segments"]
    print(f"\n{args.arch} ({args.flow}) d1, validation {validation} ({segments} segments), seeds {args.seeds}:")
    for name, row in summary.items():
        print(f"{name:8} " + "  ".join(f"{key} {v['mean']:.4g} ± {v['std'] or 0:.2g}" for key, v in row.items()))
    within = {key: abs(summary["this"][key]["mean"] - summary["baseline"][key]["mean"])
              <= (summary["baseline"][key]["std"] or 0) for key in KEYS[:3]}
    print("this code's mean within the baseline's seed spread: "
          + ", ".join(f"{key} {'yes' if ok else 'no'}" for key, ok in within.items()))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from pipeline.io import atomic_path

    with atomic_path(RESULTS) as out:
        out.write_text(json.dumps({"arch": args.arch, "flow": args.flow, "seeds": args.seeds, "validation": validation,
                                   "segments": segments, "codes": {k: str(v) for k, v in codes.items()},
                                   "runs": runs, "summary": summary, "within_spread": within}, indent=1) + "\n")


if __name__ == "__main__":
    main()
