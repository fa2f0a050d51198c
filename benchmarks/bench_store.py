"""Flow-store benchmark on real flow: codecs, write overhead, training-like read throughput, schedulers.

Real KITTI frames (sequence 00, 300 grey frames; `benchmarks.real_data` says where they are looked
for) resized to 300x94, flow from `pipeline.flow.compute_flow` (DIS for the store; bf on a few
pairs as the slow reference) over the d1, d2 and d3 consecutive pairs (547 pairs of 300 frames). Prints tables
and writes benchmarks/results/store.json. Timings are the minimum of `--repeats` runs, as wall and
CPU time.

    .venv/bin/python -m benchmarks.bench_store [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from benchmarks.real_data import CAMERA, SEQUENCE, require_real_kitti
from pipeline.datasets.kitti import open_sequence
from pipeline.flow import compute_flow
from pipeline.flowstore import compute_store, open_flow_group
from pipeline.flowstore.layout import CODEC, DEFAULT_ENCODING, ENCODINGS, decode, encode
from pipeline.frames import FrameStore, write_frame_store

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "store.json"
SIZE = (94, 300)
METHODS = (  # name, method, params, pairs
    ("dis-fast", "dis", {"preset": "fast"}, 299),
    ("dis (medium)", "dis", {}, 299),
    ("bf", "bf", {}, 16),
)
CODECS = {
    "chosen": CODEC,
    "none": None,
    "zstd1-shuffle": BloscCodec(cname="zstd", clevel=1, shuffle="shuffle"),
    "zstd1-bitshuffle": BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle"),
    "zstd3-shuffle": BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"),
    "zstd5-shuffle": BloscCodec(cname="zstd", clevel=5, shuffle="shuffle"),
    "zstd5-bitshuffle": BloscCodec(cname="zstd", clevel=5, shuffle="bitshuffle"),
    "lz4-bitshuffle": BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle"),
}


def best_of(repeats: int, fn) -> tuple[float, float, object]:
    """(minimum wall seconds, minimum CPU seconds of this process, last result) of `repeats` calls.

    CPU time is the load-robust figure on a shared machine; wall time is what a user waits."""
    walls, cpus, result = [], [], None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus), result


def make_inputs(work: Path, root: Path) -> tuple[Path, dict]:
    seq = open_sequence(root, SEQUENCE, CAMERA)
    frames = write_frame_store(work / "00.h5", seq, SIZE[1], SIZE[0], color=False)
    n = len(FrameStore(frames))
    variants = {f"00_d{s}": {"sequence": "00", "variant": f"d{s}", "step": s, "frames": list(range(0, n, s)),
                             "frame_store": str(frames), "blurred": False} for s in (1, 2, 3)}
    return frames, variants


def bench_methods(images: np.ndarray, repeats: int) -> dict:
    """Flow cost per pair of each reference method (bf on its first 16 pairs only: it is slow)."""
    out = {}
    for name, method, params, n in METHODS:
        n = min(n, len(images) - 1)  # a shorter real-frames copy than kitti_mini's 300
        a, b = images[:n], images[1:n + 1]
        compute_flow(a[:1], b[:1], method, **params)  # warm-up: imports, numba compilation
        wall, cpu, _ = best_of(repeats if n > 16 else 1, lambda: compute_flow(a, b, method, **params))
        out[name] = {"pairs": len(a), "wall_ms_per_pair": 1e3 * wall / len(a), "cpu_ms_per_pair": 1e3 * cpu / len(a)}
    return out


def bench_codecs(work: Path, flow: np.ndarray, repeats: int) -> dict:
    """Encode+write and read+decode cost, ratio and error of each encoding x codec on (N, 2, H, W) flow."""
    out = {}
    for encoding, (dtype, scale, fill) in ENCODINGS.items():
        for name, codec in CODECS.items():
            store = zarr.storage.LocalStore(work / f"codec-{encoding}-{name}.zarr")
            array = zarr.create_array(store, shape=flow.shape, chunks=(64,) + flow.shape[1:], dtype=dtype,
                                      compressors=codec, fill_value=fill, overwrite=True)

            def write():
                for start in range(0, len(flow), 64):
                    array[start:start + 64] = encode(flow[start:start + 64], encoding)

            def read():
                return np.concatenate([decode(array[s:s + 64], encoding, scale, "bench")
                                       for s in range(0, len(flow), 64)])

            write_wall, write_cpu, _ = best_of(repeats, write)
            read_wall, read_cpu, back = best_of(repeats, read)
            stored = array.nbytes_stored()
            out[f"{encoding}/{name}"] = {
                "ratio": array.nbytes / stored, "ratio_vs_float32": flow.nbytes / stored, "MB": stored / 1e6,
                "write_cpu_ms_per_pair": 1e3 * write_cpu / len(flow),
                "write_wall_ms_per_pair": 1e3 * write_wall / len(flow),
                "read_cpu_ms_per_pair": 1e3 * read_cpu / len(flow),
                "read_wall_ms_per_pair": 1e3 * read_wall / len(flow),
                "max_error_px": float(np.abs(back - flow).max()),
            }
    return out


def bench_compute_store(work: Path, variants: dict, images: np.ndarray, method: str, repeats: int) -> dict:
    """compute_store (local threads) against a bare compute_flow loop over the same pairs, per encoding."""
    pairs = [(frames[:-1], frames[1:]) for frames in (images[v["frames"]] for v in variants.values())]
    bare_wall, bare_cpu, _ = best_of(repeats, lambda: [compute_flow(a, b, method) for a, b in pairs])
    out = {}
    for encoding in ENCODINGS:
        summaries = []

        def run():
            store = work / f"write-{encoding}-{len(summaries)}.zarr"
            summaries.append(compute_store(str(store), variants, method, {}, dtype=encoding, progress=False))

        wall, cpu, _ = best_of(repeats, run)
        best = min(summaries, key=lambda s: s["write_seconds"] / s["flow_seconds"])
        out[encoding] = {"wall_s": wall, "cpu_s": cpu, "bare_wall_s": bare_wall, "bare_cpu_s": bare_cpu,
                         "cpu_overhead": cpu / bare_cpu - 1,
                         "in_task_write_over_flow": best["write_seconds"] / best["flow_seconds"]}
    return out


def bench_read(store: str, groups: list[str], repeats: int, buffer_chunks: int = 4, seed: int = 0) -> dict:
    """Training-like access: whole chunks in random order, samples shuffled within a buffer of chunks."""
    rng = np.random.default_rng(seed)
    opened = [open_flow_group(store, name) for name in groups]
    chunks = [(g, bounds) for g in opened for bounds in g.chunk_bounds()]
    total = sum(len(g) for g in opened)

    def epoch():
        buffer, seen = [], 0
        for position, k in enumerate(rng.permutation(len(chunks))):
            g, (start, stop) = chunks[k]
            buffer.append(g.read(start, stop))
            if len(buffer) == buffer_chunks or position == len(chunks) - 1:
                flow, pose = (np.concatenate(parts) for parts in zip(*buffer))
                for i in rng.permutation(len(flow)):
                    sample = (flow[i], pose[i])  # what a training loader yields
                    seen += sample[0].shape == (2,) + SIZE
                buffer = []
        return seen

    wall, cpu, seen = best_of(repeats, epoch)
    assert seen == total
    g = opened[0]
    picks = rng.integers(0, len(g), 200)
    single_wall, single_cpu, _ = best_of(repeats, lambda: [g.read(int(i), int(i) + 1) for i in picks])
    return {"samples": total, "buffer_chunks": buffer_chunks,
            "chunked_per_s_wall": total / wall, "chunked_per_s_cpu": total / cpu,
            "single_per_s_wall": len(picks) / single_wall, "single_per_s_cpu": len(picks) / single_cpu}


def bench_schedulers(work: Path, variants: dict, method: str, repeats: int) -> dict:
    """Wall time of compute_store with local threads and with a LocalCluster of 2 spawned processes."""
    out = {}
    for scheduler in (None, "processes"):
        runs = []

        def run():
            runs.append(compute_store(str(work / f"sched-{scheduler}-{len(runs)}.zarr"), variants, method, {},
                                      scheduler=scheduler, progress=False))

        out[scheduler or "threads"] = {"wall_s": best_of(repeats, run)[0]}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    root = require_real_kitti("bench_store")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        frames, variants = make_inputs(work, root)
        with FrameStore(frames) as fs:
            images = fs.read(range(len(fs)))[..., 0]
        methods = bench_methods(images, args.repeats)
        flow = compute_flow(images[:-1], images[1:], "dis")
        codecs = bench_codecs(work, flow, args.repeats)
        chosen = codecs[f"{DEFAULT_ENCODING}/chosen"]
        for row in methods.values():
            row["write_over_flow_cpu"] = chosen["write_cpu_ms_per_pair"] / row["cpu_ms_per_pair"]
        stored = bench_compute_store(work, variants, images, "dis", args.repeats)
        read = {enc: bench_read(str(work / f"write-{enc}-0.zarr"), list(variants), args.repeats) for enc in ENCODINGS}
        schedulers = bench_schedulers(work, {"00_d1": variants["00_d1"]}, "dis", args.repeats)
    result = {
        "machine": "2 shared CPU cores loaded by other jobs; minimum of repeats; CPU time is the load-robust figure",
        "data": {"frames": f"{root} {SEQUENCE}, {len(images)} grey frames", "frame_count": len(images), "size": SIZE,
                 "pairs": sum(len(v["frames"]) - 1 for v in variants.values()),
                 "dis_mean_abs_px": float(np.abs(flow).mean()), "dis_max_abs_px": float(np.abs(flow).max())},
        "chosen": {"encoding": DEFAULT_ENCODING, "codec": CODEC.to_dict()},
        "methods": methods, "codecs": codecs, "compute_store": stored, "read": read, "schedulers_d1": schedulers,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2, default=str))
    print_tables(result)


def print_tables(result: dict) -> None:
    d = result["data"]
    print(f"real flow: {d['frames']} at {d['size'][1]}x{d['size'][0]}; DIS |flow| mean {d['dis_mean_abs_px']:.2f} px, "
          f"max {d['dis_max_abs_px']:.1f} px; {result['machine']}")
    print("\ncodecs on the d1 DIS flow, 64-pair chunks (ratio vs the stored dtype's raw bytes, then vs float32)")
    print(f"{'codec':<26}{'ratio':>6}{'vs f32':>7}{'MB':>6}{'write ms/pair':>15}{'read ms/pair':>14}{'max err px':>11}")
    for name, r in result["codecs"].items():
        print(f"{name:<26}{r['ratio']:6.2f}{r['ratio_vs_float32']:7.2f}{r['MB']:6.1f}{r['write_cpu_ms_per_pair']:15.3f}"
              f"{r['read_cpu_ms_per_pair']:14.3f}{r['max_error_px']:11.4f}")
    print(f"\nwrite overhead of the chosen layout ({result['chosen']['encoding']}, {CODEC.cname.value} "
          f"{CODEC.shuffle.value}) against each method's flow, CPU ms per pair")
    print(f"{'method':<14}{'flow cpu':>10}{'flow wall':>11}{'write/flow':>12}")
    for name, r in result["methods"].items():
        print(f"{name:<14}{r['cpu_ms_per_pair']:10.2f}{r['wall_ms_per_pair']:11.2f}{r['write_over_flow_cpu']:12.1%}")
    print(f"\ncompute_store (dis, {d['pairs']} pairs, local threads) against a bare compute_flow loop")
    for enc, r in result["compute_store"].items():
        print(f"{enc:<10} cpu {r['cpu_s']:.2f} s vs {r['bare_cpu_s']:.2f} s ({r['cpu_overhead']:+.1%}); "
              f"wall {r['wall_s']:.2f} s vs {r['bare_wall_s']:.2f} s; "
              f"in-task write/flow {r['in_task_write_over_flow']:.1%}")
    print("\ntraining-like reads (random whole chunks, shuffled in a 4-chunk buffer) vs single random samples, "
          "samples/s")
    for enc, r in result["read"].items():
        print(f"{enc:<10} chunked {r['chunked_per_s_cpu']:7.0f} (cpu) {r['chunked_per_s_wall']:7.0f} (wall); "
              f"single {r['single_per_s_cpu']:5.0f} (cpu) {r['single_per_s_wall']:5.0f} (wall)")
    print(f"\nschedulers (dis, d1, {d['frame_count'] - 1} pairs, wall): " + ", ".join(
        f"{k} {v['wall_s']:.2f} s" for k, v in result["schedulers_d1"].items()))
    print(f"\nwritten {RESULTS}")


if __name__ == "__main__":
    main()
