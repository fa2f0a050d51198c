"""Where and in which precision a network runs: CPU threads, CUDA, mixed-precision compute type."""

from __future__ import annotations

import os
from pathlib import Path

import torch


def physical_cores() -> int:
    """Physical CPU cores (hyper-threads do not speed up convolutions), at least 1."""
    try:
        import psutil

        return max(1, psutil.cpu_count(logical=False) or os.cpu_count() or 1)
    except ImportError:
        return max(1, os.cpu_count() or 1)


PRECISIONS = ("auto", "float32", "bfloat16", "float16")


def autocast_dtype(device: torch.device, precision: str = "auto") -> torch.dtype | None:
    """The compute type of `precision` on `device` (None: float32, no autocast). "auto": float16 on
    CUDA (with a grad scaler), bfloat16 on a CPU with native bf16 matrix units (AMX or AVX512-BF16:
    about 2x faster LS-VO training on 2 cores), float32 elsewhere, where emulated half precision
    would be slower. The other values force their type (params.yaml `train.precision`)."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; expected one of {', '.join(PRECISIONS)}")
    if precision != "auto":
        return None if precision == "float32" else getattr(torch, precision)
    if device.type == "cuda":
        return torch.float16
    if device.type == "cpu" and cpu_has_native_bf16():
        return torch.bfloat16
    return None


def cpu_flags() -> set[str]:
    """The ISA flags this CPU advertises (Linux /proc/cpuinfo; empty elsewhere)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    return {flag for line in info.splitlines() if line.startswith("flags") for flag in line.split(":", 1)[1].split()}


def cpu_has_native_bf16() -> bool:
    """Whether this CPU advertises AMX-BF16 or AVX512-BF16."""
    flags = cpu_flags()
    return "amx_bf16" in flags or "avx512_bf16" in flags


def precision_name(dtype: torch.dtype | None) -> str:
    """The name a run records for its compute type: float32 without autocast, else bfloat16 / float16."""
    return "float32" if dtype is None else str(dtype).removeprefix("torch.")
