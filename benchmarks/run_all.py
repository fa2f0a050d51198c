"""Run every benchmark in one command; print one table and write benchmarks/results/all.json.

Each benchmark runs in its own process (so its peak memory is its own, read from wait4) and writes
its own JSON under benchmarks/results/. The per-stage wall times and peak memory of the last
`make run` (benchmarks/results/pipeline_stages.jsonl) are added when present. Those that need real
KITTI frames (REAL_FRAMES) are skipped, with one line saying how to get them, where there are none
(`benchmarks.real_data`); a skip is no failure.

    python -m benchmarks.run_all [--only flow store ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.real_data import real_kitti, skip_line

RESULTS = Path(__file__).resolve().parent / "results"
BENCHMARKS = {
    "flow": ["benchmarks.bench_flow"],
    "flownet": ["benchmarks.bench_flownet", "--repeats", "2"],
    "store": ["benchmarks.bench_store", "--repeats", "2"],
    "models": ["benchmarks.bench_models", "--repeats", "2"],
    "roofline": ["benchmarks.bench_roofline", "--rounds", "1", "--layers"],
    "baseline": ["benchmarks.bench_baseline", "--blur-radius", "10"],
    "synthetic": ["benchmarks.bench_synthetic", "--frames", "40", "--sequences", "08"],
}
REAL_FRAMES = {"store", "baseline"}  # these read KITTI 00's grey frames


def run_benchmark(args: list[str]) -> dict:
    """Run `python -m args...`; return wall seconds, peak memory (MB) and the exit code."""
    started = time.perf_counter()
    process = subprocess.Popen([sys.executable, "-m", *args], cwd=RESULTS.parents[1])
    _, status, usage = os.wait4(process.pid, 0)
    return {"seconds": round(time.perf_counter() - started, 1), "peak_mb": round(usage.ru_maxrss / 1024),
            "exit_code": os.waitstatus_to_exitcode(status)}


def pipeline_stages() -> list[dict]:
    path = RESULTS / "pipeline_stages.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHMARKS), default=sorted(BENCHMARKS))
    names = parser.parse_args().only
    RESULTS.mkdir(parents=True, exist_ok=True)
    summary = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
               "benchmarks": {}, "pipeline_stages": pipeline_stages()}
    for name in names:
        print(f"\n=== {name}", flush=True)
        if name in REAL_FRAMES and real_kitti() is None:
            print(line := skip_line(f"bench_{name}"), flush=True)
            summary["benchmarks"][name] = {"skipped": line}
            continue
        summary["benchmarks"][name] = run_benchmark(BENCHMARKS[name])
    print(f"\n{'benchmark':<12}{'seconds':>10}{'peak MB':>10}{'exit':>6}")
    for name, row in summary["benchmarks"].items():
        if "skipped" in row:
            print(f"{name:<12}  skipped: no real KITTI frames")
            continue
        print(f"{name:<12}{row['seconds']:>10.1f}{row['peak_mb']:>10}{row['exit_code']:>6}")
    if summary["pipeline_stages"]:
        print(f"\n{'pipeline stage (last make run)':<48}{'seconds':>10}{'CPU s':>10}{'peak MB':>10}")
        for row in summary["pipeline_stages"]:
            cpu = f"{row['cpu_seconds']:.1f}" if "cpu_seconds" in row else "-"  # rows before 2026-12-15 lack it
            print(f"{row['command']:<48}{row['seconds']:>10.1f}{cpu:>10}{row['peak_mb']:>10}")
    (RESULTS / "all.json").write_text(json.dumps(summary, indent=1) + "\n")
    if any(row.get("exit_code") for row in summary["benchmarks"].values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
