"""Learning-rate schedules shared by the VO trainer and FlowNet pretraining."""

from __future__ import annotations

import math

import torch

from pipeline.errors import InputError

LR_SCHEDULES = ("constant", "cosine")


def learning_rate(lr: float, schedule: str, step: int, steps: int) -> float:
    """Rate of step ``step`` (0-based) of ``steps``: ``lr`` throughout (constant), or the cosine decay
    lr * (1 + cos(pi * step / steps)) / 2 from lr to nearly 0 (cosine; short runs end far lower in
    loss with it)."""
    if schedule == "constant":
        return lr
    if schedule == "cosine":
        return lr * 0.5 * (1.0 + math.cos(math.pi * step / steps))
    raise InputError(f"unknown learning-rate schedule {schedule!r}: expected one of {', '.join(LR_SCHEDULES)}")


def set_learning_rate(optimizer: torch.optim.Optimizer, rate: float) -> None:
    """Every parameter group of `optimizer` at `rate` from its next step on."""
    for group in optimizer.param_groups:
        group["lr"] = rate
