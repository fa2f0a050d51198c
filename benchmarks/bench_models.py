"""LS-VO and ST-VO speed with the flow-store loader in the loop, at KITTI's 2x94x300 input.

A temporary Zarr store in the flow store layout (float16, 64-pair chunks, the store's codec) holds
smooth random flow. Measured, each the best of `--repeats` runs (the machine is shared):
- loader: samples/s of `ChunkLoader` alone (shuffled 4-chunk windows, batch 32), raw and colour;
- inference: ms/sample of the network alone, plain eager (contiguous, no_grad: the reference) and
  as `Predictor` runs it (channels-last, inference mode) at batch 32 and 128, and of
  `Predictor.targets` reading the store (loader in the loop, checkpoint loaded beforehand; the
  `amp` run's checkpoint, so it predicts in the training precision, as the pipeline does);
- training: samples/s of plain eager steps on an in-memory batch (the reference: default Adam,
  contiguous) and of warm `train()` epochs (loader in the loop, fused Adam, channels-last, batch
  32; the epoch time excludes the checkpoint write) in float32 and with `amp` (bf16 autocast where
  the CPU has native bf16, else float32 again), and the raw loader's margin over the float32 rate
  (must be >= 5x).

    .venv/bin/python -m benchmarks.bench_models [--repeats 2] [--pairs 128] [--threads N]

Prints a table and writes benchmarks/results/models.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import zarr

from pipeline.config import Params
from pipeline.experiments import Run
from pipeline.flowstore import open_flow_group
from pipeline.flowstore.layout import CODEC
from pipeline.io import atomic_path
from pipeline.models import build_model
from pipeline.models.losses import total_loss
from pipeline.vo.device import autocast_dtype, physical_cores
from pipeline.vo.loader import ChunkLoader, batch_transform, split_chunks
from pipeline.vo.predict import Predictor
from pipeline.vo.train import train
from stages.train import config as train_config

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "models.json"
HW = (94, 300)
CHUNK = 64


def write_store(path: Path, pairs: int, seed: int = 0) -> str:
    """One group `00_d1` of smooth random flow (a few px, like KITTI at 300x94) with random targets."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:HW[0], 0:HW[1]] / np.array(HW).reshape(2, 1, 1)
    coeffs = rng.normal(0, 4, (pairs, 2, 3))
    flow = coeffs[..., :1, None] + coeffs[..., 1:2, None] * xx + coeffs[..., 2:3, None] * yy
    flow += rng.normal(0, 0.2, flow.shape)
    group = zarr.open_group(str(path), mode="w", zarr_format=3).create_group("00_d1")
    group.create_array("flow", data=flow.astype(np.float16), chunks=(CHUNK, 2, *HW), compressors=CODEC)
    group.create_array("pairs", data=np.stack([np.arange(pairs), np.arange(1, pairs + 1)], 1).astype(np.int64))
    group.create_array("pose_rel", data=rng.normal(0, 0.1, (pairs, 6)))
    group.attrs.update(complete=True, encoding="float16", scale=1.0, sequence="00")
    return str(path)


def best(fn, repeats: int) -> float:
    """Minimum wall time of `repeats` calls of fn()."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        fn()
        times.append(time.perf_counter() - began)
    return min(times)


def loader_rate(store: str, encoding: str, repeats: int) -> float:
    group = open_flow_group(store, "00_d1")
    chunks, _ = split_chunks([group], ["00_d1"], ())
    loader = ChunkLoader([group], chunks, 32, batch_transform(encoding, 1 / 255, "euler", 32.0), shuffle=True)
    return loader.samples / best(lambda: sum(1 for _ in loader.epoch(0)), repeats)


def inference_ms(arch: str, batch: int, repeats: int, fast: bool = True) -> float:
    """ms/sample of the network alone: fast = channels-last + inference mode (as `Predictor`),
    else plain eager (contiguous, no_grad), the reference the issue's numbers were taken with."""
    layout = torch.channels_last if fast else torch.contiguous_format
    model = build_model(arch, HW).to(memory_format=layout).eval()
    x = torch.randn(batch, 2, *HW).contiguous(memory_format=layout)
    with torch.inference_mode() if fast else torch.no_grad():
        model(x)
        return 1e3 * best(lambda: model(x), repeats) / batch


def plain_training_rate(arch: str, repeats: int) -> float:
    """samples/s of plain eager steps on one in-memory batch of 32 (no loader): the reference."""
    model = build_model(arch, HW)
    optimizer = torch.optim.Adam(model.parameters())
    x, y = torch.randn(32, 2, *HW) / 255, torch.randn(32, 6)

    def step() -> None:
        pose, recon = model(x)
        loss = total_loss(pose, y, recon, x, pose_kind="paper", beta=20.0, flow_kind="signed", flow_weight=1.0)["loss"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step()
    return 32 / best(step, repeats + 1)


def training_rate(store: str, arch: str, pairs: int, repeats: int, threads: int, folder: Path,
                  amp: bool) -> float:
    """samples/s of warm `train()` epochs (the best after the first; loader in the loop, without the
    checkpoint write), in float32 or with mixed precision (`amp`: bf16 autocast on a CPU with AMX)."""
    config = dataclasses.replace(train_config(Params.load(ROOT / "params.yaml"), Run("bf", arch, "d1", 0)),
                                 epochs=repeats + 1, batch_size=32, precision="auto" if amp else "float32",
                                 val_sequences=())
    history = train([(store, "00_d1")], folder / arch, config, num_threads=threads, progress=False, resume=False)
    return pairs / min(row["seconds"] for row in history[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--pairs", type=int, default=128, help="pairs in the store (one training epoch)")
    parser.add_argument("--threads", type=int, default=physical_cores())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    amp_name = str(autocast_dtype(torch.device("cpu"))).removeprefix("torch.")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        store = write_store(folder / "bench.zarr", args.pairs)
        loader = {enc: loader_rate(store, enc, args.repeats) for enc in ("raw", "color")}
        torch.manual_seed(0)
        for arch in ("stvo", "lsvo"):
            train_rate = training_rate(store, arch, args.pairs, args.repeats, args.threads, folder, amp=False)
            amp_rate = training_rate(store, arch, args.pairs, args.repeats, args.threads, folder, amp=True)
            predictor = Predictor.load(folder / arch / "model.pt", "cpu")  # the amp run's: predicts as trained
            predict_s = best(lambda: predictor.targets(store, "00_d1", 128), args.repeats)
            rows.append({
                "arch": arch,
                "infer_ms_per_sample_b32_plain": inference_ms(arch, 32, args.repeats + 1, fast=False),
                "infer_ms_per_sample_b32": inference_ms(arch, 32, args.repeats + 1),
                "infer_ms_per_sample_b128": inference_ms(arch, 128, args.repeats),
                "predict_ms_per_sample": 1e3 * predict_s / args.pairs,
                "train_plain_samples_per_s": plain_training_rate(arch, args.repeats),
                "train_samples_per_s": train_rate,
                "train_amp_samples_per_s": amp_rate,
                "loader_over_train_raw": loader["raw"] / train_rate,
            })
    result = {
        "machine": {"cpus": os.cpu_count(), "threads": args.threads, "torch": torch.__version__,
                    "amp_dtype": amp_name,
                    "python": platform.python_version(), "load_before": load_before, "load_after": os.getloadavg()},
        "pairs": args.pairs, "repeats": args.repeats, "input": [2, *HW],
        "loader_samples_per_s": loader, "models": rows,
    }
    print(f"loader: raw {loader['raw']:.0f} samples/s, colour {loader['color']:.0f} samples/s")
    columns = [("infer_ms_per_sample_b32_plain", "infer b32 plain ms"), ("infer_ms_per_sample_b32", "infer b32 ms"),
               ("infer_ms_per_sample_b128", "infer b128 ms"), ("predict_ms_per_sample", "predict ms"),
               ("train_plain_samples_per_s", "train plain /s"), ("train_samples_per_s", "train /s"),
               ("train_amp_samples_per_s", f"train {amp_name} /s"),
               ("loader_over_train_raw", "loader/train")]
    print("  ".join(["arch", *(title for _, title in columns)]))
    for r in rows:
        print("  ".join([f"{r['arch']:<4}", *(f"{r[key]:>{len(title)}.2f}" for key, title in columns)]))
    print(f"threads {args.threads}, load average before {load_before[0]:.1f}, after {os.getloadavg()[0]:.1f}")
    with atomic_path(RESULTS) as out:
        out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
