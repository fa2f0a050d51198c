"""Mean and spread of several runs' evaluations: repeated `--est` runs, or training seeds.

Input: a sequence of R ``results.Evaluation`` (``kitti_metric.evaluate_sequences``' return value),
all made with the same ``Settings``.

Scalar metrics are the numeric leaves of an evaluation (or of one of its sequences' errors), named
by their dotted path of fields, as in its JSON: ``t_err_pct``, ``r_err_deg_per_m``, ``segments``,
``ate.rmse``, ``rpe.frames.t.rmse``, ``rpe.metres.r.median``, ``sequence_mean.t_err_pct``,
``ate_sim3_rmse_m``, ``projected_rotations``, ... Rows (per length and per speed), the settings, the
sequences of an evaluation and a sequence's alignment (``NOT_METRICS``), and the count of sequences
behind the sequence mean (``results.NOT_A_METRIC``) are not metrics.

For each metric with values ``x_1..x_R`` (None where a run has no value, e.g. a sequence under
100 m or one a run lacks), over the n values present:

* ``mean = sum x / n``;
* ``std = sqrt(sum (x - mean)^2 / (n - ddof))`` with ``ddof = 1`` (the sample standard deviation);
  None for n < 2;
* ``n`` and ``values`` (all R, None kept, in run order).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields, is_dataclass

from pipeline.evaluation.results import Aggregate, Errors, Evaluation, Settings, Spread
from pipeline.evaluation.trajectory import Similarity

NOT_METRICS: tuple[type, ...] = (Settings, Similarity)  # records of how a run was scored, not of how well
DDOF = 1


def scalar_metrics(record: object, prefix: str = "") -> dict[str, float | None]:
    """Numeric leaves of a record (an Evaluation, a sequence's errors, ...) by dotted path, None leaves kept.

    e.g. an Evaluation -> {"segments": 498, "t_err_pct": 0.70, ..., "ate.count": 2100, "ate.rmse": 7.8, ...}.
    """
    out: dict = {}
    for name, value in ((f.name, getattr(record, f.name)) for f in fields(record) if f.metadata.get("metric", True)):
        if is_dataclass(value) and not isinstance(value, NOT_METRICS):
            out |= scalar_metrics(value, f"{prefix}{name}.")
        elif value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
            out[prefix + name] = value
    return out


def spread(values: Sequence[float | None]) -> Spread:
    """Values of one metric over the runs -> their Spread; see the module docstring."""
    present = [float(v) for v in values if v is not None]
    n = len(present)
    mean = sum(present) / n if n else None
    std = math.sqrt(sum((v - mean) ** 2 for v in present) / (n - DDOF)) if n > DDOF else None
    return Spread(mean, std, n, tuple(values))


def _table(entries: Sequence[Errors | None]) -> dict[str, Spread]:
    metrics = [scalar_metrics(entry) if entry is not None else {} for entry in entries]
    keys = list(dict.fromkeys(key for m in metrics for key in m))
    return {key: spread([m.get(key) for m in metrics]) for key in keys}


def aggregate_runs(evaluations: Sequence[Evaluation]) -> Aggregate:
    """Mean ± std of every scalar metric over R runs' evaluations, run-level and per sequence.

    "sequences" holds the union of all runs' sequences, sorted. ValueError for no runs or runs
    evaluated with different settings (naming the settings that differ).
    """
    if not evaluations:
        raise ValueError("no evaluations to aggregate")
    settings = evaluations[0].settings
    differing = sorted({f.name for e in evaluations for f in fields(Settings)
                        if getattr(e.settings, f.name) != getattr(settings, f.name)})
    if differing:
        raise ValueError(f"runs evaluated with different settings: {', '.join(differing)}")
    names = sorted({name for e in evaluations for name in e.sequences})
    return Aggregate(len(evaluations), DDOF, settings, _table(evaluations),
                     {name: _table([e.sequences.get(name) for e in evaluations]) for name in names})
