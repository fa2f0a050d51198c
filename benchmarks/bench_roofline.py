"""Training against the machine's roof: LS-VO and ST-VO samples/s, FLOP and GFLOP/s beside the measured peak.

For each network, input size and precision this CPU runs natively (float32; bfloat16 where it has
bf16 units), a fresh process trains warm `train()` epochs on a temporary flow store (int16, the
pipeline's encoding and codec; loader in the loop, validation off): samples/s is the pairs of an
epoch over its wall time, the median of the warm epochs, then the median over `--rounds`. FLOP per
sample are counted from the layer shapes (`pipeline.models.summary.training_flops`: forward,
weight and input gradients of every weighted layer, 2 FLOP a multiply-add, as a direct computation
does them), so GFLOP/s is the "effective" rate: a layer computed by fast transforms (LS-VO's conv2,
`pipeline.models.fastconv`) does fewer operations than counted and can pass the matmul peak.

The roof, measured in the same run: a 4096 x 4096 float32 matmul through torch (and bf16 where
native) on the same threads, the best of 5, and the memory bandwidth of a 512 MB copy. With
`--baseline PATH` (a checkout of other code, e.g. `git worktree add /tmp/base <commit>`), each
round measures that code's trainings too, alternating with this one's, so the comparison shares
the host's state (a shared machine's speed drifts by 2x within a day). `--layers` adds, per
network, where the time of one batch of 32 goes: each top-level layer alone, forward and backward,
in the training's memory format (channels-last), and the optimizer step.

    .venv/bin/python -m benchmarks.bench_roofline [--baseline PATH] [--rounds 3] [--layers]

Prints tables and writes benchmarks/results/roofline.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "roofline.json"
SIZES = {"150x47": (47, 150), "300x94": (94, 300)}  # network input width x height -> (H, W)
PAIRS = {("lsvo", "150x47"): 256, ("lsvo", "300x94"): 96, ("stvo", "150x47"): 1024, ("stvo", "300x94"): 512}
ISA_FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
BATCH = 32


def best_seconds(fn, repeats: int) -> float:
    """The minimum wall time of `repeats` calls of fn() after one warm-up call."""
    from benchmarks.bench_models import best

    fn()
    return best(fn, repeats)


def machine() -> dict:
    """CPU model, ISA flags, core count and library versions."""
    import torch

    from pipeline.vo.device import cpu_flags

    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")),
                 platform.processor())
    flags = cpu_flags()
    return {"cpu": model, "isa": [f for f in ISA_FLAGS if f in flags], "cpus": os.cpu_count(),
            "torch": torch.__version__, "python": platform.python_version()}


def peaks(threads: int) -> dict:
    """The roof: float32 (and native bf16) matmul GFLOP/s and copy bandwidth GB/s."""
    import torch

    from pipeline.vo.device import cpu_has_native_bf16

    torch.set_num_threads(threads)
    n = 4096
    result = {}
    for dtype in (torch.float32, torch.bfloat16) if cpu_has_native_bf16() else (torch.float32,):
        a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
        result[f"matmul_{str(dtype).removeprefix('torch.')}_gflops"] = 2 * n**3 / best_seconds(lambda: a @ b, 5) / 1e9
    source = torch.ones(128 * 2**20)  # 512 MB
    target = torch.empty_like(source)
    result["copy_gb_per_s"] = 2 * source.nbytes / best_seconds(lambda: target.copy_(source), 5) / 1e9
    return result


def roof_rate(flops: float, params: int, peak_gflops: float, bandwidth_gb: float) -> float:
    """Samples/s the roof allows a training step of `BATCH`: its FLOP at the matmul peak, or, when
    slower, the memory traffic no step avoids at the copy bandwidth, 40 bytes a float32 parameter
    (weights read forward and backward, the gradient written, Adam reading weight, gradient and two
    moments and writing three). Activations are left out: a floor, not an estimate."""
    seconds = max(BATCH * flops / (peak_gflops * 1e9), 40 * params / (bandwidth_gb * 1e9))
    return BATCH / seconds


def write_store(path: Path, hw: tuple[int, int], pairs: int) -> str:
    """One complete group `00_d1` of smooth random int16 flow (a few px) and random targets."""
    import numpy as np
    import zarr

    from pipeline.flowstore.layout import CODEC, encode

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:hw[0], 0:hw[1]] / np.array(hw).reshape(2, 1, 1)
    coeffs = rng.normal(0, 4, (pairs, 2, 3))
    flow = coeffs[..., :1, None] + coeffs[..., 1:2, None] * xx + coeffs[..., 2:3, None] * yy
    flow += rng.normal(0, 0.2, flow.shape)
    group = zarr.open_group(str(path), mode="w", zarr_format=3).create_group("00_d1")
    group.create_array("flow", data=encode(flow, "int16"), chunks=(64, 2, *hw), compressors=CODEC)
    group.create_array("pairs", data=np.stack([np.arange(pairs), np.arange(1, pairs + 1)], 1).astype(np.int64))
    group.create_array("pose_rel", data=rng.normal(0, 0.1, (pairs, 6)))
    group.attrs.update(complete=True, encoding="int16", scale=0.01, sequence="00")
    return str(path)


def layer_times(arch: str, hw: tuple[int, int], threads: int, repeats: int = 5) -> list[dict]:
    """ms of forward and backward per top-level layer alone (batch 32, channels-last, float32), and of
    the optimizer step; each layer sees the inputs it gets in the network."""
    import torch

    from pipeline.models import build_model

    torch.set_num_threads(threads)
    model = build_model(arch, hw).to(memory_format=torch.channels_last)
    calls: dict[str, tuple] = {}

    def keep(name: str):
        def hook(module, args, kwargs) -> None:
            calls.setdefault(name, (module, args, kwargs))

        return hook

    hooks = [module.register_forward_pre_hook(keep(name), with_kwargs=True) for name, module in model.named_children()]
    with torch.no_grad():
        model(torch.randn(BATCH, 2, *hw).contiguous(memory_format=torch.channels_last) / 50)
    for hook in hooks:
        hook.remove()
    rows = []
    for index, (name, (module, args, kwargs)) in enumerate(calls.items()):
        inputs = [a.detach().clone().requires_grad_(index > 0) if isinstance(a, torch.Tensor) else a for a in args]
        output = module(*inputs, **kwargs)
        grad = torch.randn_like(output)

        def forward() -> None:
            module(*inputs, **kwargs)

        def forward_backward() -> None:
            module(*inputs, **kwargs).backward(grad)

        if not output.requires_grad:
            rows.append({"layer": name, "forward_ms": 1e3 * best_seconds(forward, repeats), "backward_ms": 0.0})
            continue
        fwd = best_seconds(forward, repeats)
        rows.append({"layer": name, "forward_ms": 1e3 * fwd,
                     "backward_ms": 1e3 * max(best_seconds(forward_backward, repeats) - fwd, 0.0)})
    optimizer = torch.optim.Adam(model.parameters(), fused=True)
    for p in model.parameters():
        p.grad = torch.randn_like(p)
    rows.append({"layer": "optimizer (fused Adam)", "forward_ms": 0.0,
                 "backward_ms": 1e3 * best_seconds(optimizer.step, repeats)})
    return rows


def worker(arch: str, size: str, precision: str, epochs: int, threads: int, layers: bool) -> dict:
    """One measurement in this process (run with the code under test first on PYTHONPATH)."""
    import dataclasses

    import pipeline
    from pipeline.config import Params
    from pipeline.experiments import Run
    from pipeline.vo.train import train
    from stages.train import config as train_config

    code = Path(pipeline.__file__).resolve().parents[1]
    hw, pairs = SIZES[size], PAIRS[(arch, size)]
    with tempfile.TemporaryDirectory() as tmp:
        store = write_store(Path(tmp) / "bench.zarr", hw, pairs)
        config = dataclasses.replace(train_config(Params.load(code / "params.yaml"), Run("bf", arch, "d1", 0)),
                                     epochs=epochs, batch_size=BATCH, precision=precision, val_sequences=())
        history = train([(store, "00_d1")], Path(tmp) / arch, config, num_threads=threads, progress=False,
                        resume=False)
    result = {"code": str(code), "samples_per_s": pairs / statistics.median(row["seconds"] for row in history[1:])}
    if layers:
        result["layers"] = layer_times(arch, hw, threads)
    return result


def run_with_code(code: Path, args: list[str], what: str) -> dict:
    """`python args...` in a fresh process importing the pipeline from the checkout `code` (first on
    PYTHONPATH, before this environment's editable install); its last line of output read as JSON."""
    done = subprocess.run([sys.executable, *args], env={**os.environ, "PYTHONPATH": str(code)}, cwd=code,
                          capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"{code}: {what} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


def measure(code: Path, arch: str, size: str, precision: str, epochs: int, threads: int, layers: bool) -> dict:
    """`worker` in a fresh process importing the pipeline from `code`."""
    args = [str(Path(__file__).resolve()), "--worker", arch, size, precision, "--epochs", str(epochs),
            "--threads", str(threads), *(["--layers"] if layers else [])]
    return run_with_code(code, args, f"{arch} {size} {precision}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="a checkout of other code, measured alternately")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=3, help="epochs per measurement (the first is warm-up)")
    parser.add_argument("--sizes", nargs="+", choices=sorted(SIZES), default=sorted(SIZES))
    parser.add_argument("--archs", nargs="+", choices=("lsvo", "stvo"), default=["lsvo", "stvo"])
    parser.add_argument("--layers", action="store_true", help="per-layer times of one batch")
    parser.add_argument("--threads", type=int)
    parser.add_argument("--worker", nargs=3, metavar=("ARCH", "SIZE", "PRECISION"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    from pipeline.vo.device import cpu_has_native_bf16, physical_cores

    threads = args.threads or physical_cores()
    if args.worker:
        print(json.dumps(worker(*args.worker, args.epochs, threads, args.layers)))
        return
    from pipeline.models.summary import summarize, training_flops

    precisions = ["float32", *(["bfloat16"] if cpu_has_native_bf16() else [])]
    codes = {"this": ROOT, **({"baseline": args.baseline.resolve()} if args.baseline else {})}
    roof = peaks(threads)
    load_before = os.getloadavg()
    cases = [(arch, size, precision) for arch in args.archs for size in args.sizes for precision in precisions]
    runs: dict[tuple, list[dict]] = {}
    for round_ in range(args.rounds):
        for case in cases:
            for name, code in codes.items():
                result = measure(code, *case, args.epochs, threads, args.layers and round_ == 0)
                runs.setdefault((name, *case), []).append(result)
                print(f"round {round_ + 1}: {name} {' '.join(case)} {result['samples_per_s']:.1f} samples/s", flush=True)
    rows = []
    for (name, arch, size, precision), results in runs.items():
        rate = statistics.median(r["samples_per_s"] for r in results)
        summary = summarize(arch, SIZES[size])
        flops = training_flops(summary)
        peak = roof[f"matmul_{precision}_gflops"]
        attainable = roof_rate(flops, summary["params"], peak, roof["copy_gb_per_s"])
        rows.append({"code": name, "arch": arch, "input": size, "precision": precision, "samples_per_s": rate,
                     "rounds": [r["samples_per_s"] for r in results], "gflop_per_sample": flops / 1e9,
                     "gflops": rate * flops / 1e9, "percent_of_peak": 100 * rate * flops / 1e9 / peak,
                     "roof_samples_per_s": attainable, "percent_of_roof": 100 * rate / attainable,
                     **({"layers": results[0]["layers"]} if "layers" in results[0] else {})})
    result = {"machine": {**machine(), "threads": threads, "load_before": load_before, "load_after": os.getloadavg()},
              "roof": roof, "batch": BATCH, "epochs": args.epochs, "rounds": args.rounds,
              "pairs": {f"{a} {s}": n for (a, s), n in PAIRS.items()},
              "codes": {name: str(code) for name, code in codes.items()}, "rows": rows}
    print_tables(result)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from pipeline.io import atomic_path

    with atomic_path(RESULTS) as out:
        out.write_text(json.dumps(result, indent=1))


def print_tables(result: dict) -> None:
    m, roof = result["machine"], result["roof"]
    print(f"\n{m['cpu']} ({', '.join(m['isa'])}), {m['threads']} threads, torch {m['torch']}")
    print("roof: " + ", ".join(f"{k} {v:.1f}" for k, v in roof.items()))
    print(f"\n{'code':<9}{'arch':<6}{'input':<8}{'precision':<10}{'samples/s':>10}{'GFLOP/sample':>14}"
          f"{'GFLOP/s':>9}{'% peak':>8}{'roof /s':>9}{'% roof':>8}  rounds")
    for r in result["rows"]:
        print(f"{r['code']:<9}{r['arch']:<6}{r['input']:<8}{r['precision']:<10}{r['samples_per_s']:>10.1f}"
              f"{r['gflop_per_sample']:>14.3f}{r['gflops']:>9.1f}{r['percent_of_peak']:>8.1f}"
              f"{r['roof_samples_per_s']:>9.0f}{r['percent_of_roof']:>8.1f}  "
              + " ".join(f"{x:.1f}" for x in r["rounds"]))
    by_case: dict[tuple, dict] = {}
    for r in result["rows"]:
        by_case.setdefault((r["arch"], r["input"], r["precision"]), {})[r["code"]] = r["samples_per_s"]
    for case, rates in by_case.items():
        if len(rates) == 2:
            print(f"speed-up {' '.join(case)}: {rates['this'] / rates['baseline']:.2f}x")
    for r in result["rows"]:
        if "layers" in r:
            print(f"\nper layer, {r['code']} {r['arch']} {r['input']} (ms per batch of {result['batch']}):")
            for layer in r["layers"]:
                print(f"  {layer['layer']:<24}{layer['forward_ms']:>9.1f} fwd{layer['backward_ms']:>9.1f} bwd")


if __name__ == "__main__":
    main()
