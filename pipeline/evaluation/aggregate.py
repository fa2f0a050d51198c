"""Mean and spread of several runs' evaluations: repeated `--est` runs, or training seeds.

Input: a sequence of R evaluation dicts (``kitti_metric.evaluate_sequences``' return value or its
JSON), all made with the same settings (``SETTINGS`` keys equal).

Scalar metrics are the numeric leaves of an evaluation (or of one of its ``sequences`` entries),
named by their dotted path: ``t_err_pct``, ``r_err_deg_per_m``, ``segments``, ``ate.rmse``,
``rpe.frames.t.rmse``, ``rpe.metres.r.median``, ``sequence_mean.t_err_pct``, ``ate_sim3_rmse_m``, ...
Lists (per-length and per-speed rows), strings, the settings and the per-sequence ``alignment``
record are not metrics.

For each metric with values ``x_1..x_R`` (None where a run has no value, e.g. a sequence under
100 m or one a run lacks), over the n values present:

* ``mean = sum x / n``;
* ``std = sqrt(sum (x - mean)^2 / (n - ddof))`` with ``ddof = 1`` (the sample standard deviation);
  None for n < 2;
* ``n`` and ``values`` (all R, None kept, in run order).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

SETTINGS: tuple[str, ...] = ("mode", "fps", "step", "lengths_m", "segment_start_every", "align", "rpe_delta_frames",
                             "rpe_delta_m")
NOT_METRICS: tuple[str, ...] = (*SETTINGS, "sequences", "alignment")
DDOF = 1


def scalar_metrics(entry: Mapping, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of an evaluation (or sequence entry) by dotted path, None leaves kept.

    e.g. {"t_err_pct": 0.70, "ate": {"rmse": 7.8}} -> {"t_err_pct": 0.70, "ate.rmse": 7.8}.
    """
    out: dict = {}
    for key, value in entry.items():
        if key in NOT_METRICS:
            continue
        if isinstance(value, Mapping):
            out |= scalar_metrics(value, f"{prefix}{key}.")
        elif value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
            out[prefix + key] = value
    return out


def spread(values: Sequence[float | None]) -> dict:
    """Values of one metric over the runs -> {"mean", "std" (ddof 1), "n", "values"}; see the module docstring."""
    present = [float(v) for v in values if v is not None]
    n = len(present)
    mean = sum(present) / n if n else None
    std = math.sqrt(sum((v - mean) ** 2 for v in present) / (n - DDOF)) if n > DDOF else None
    return {"mean": mean, "std": std, "n": n, "values": list(values)}


def _table(entries: Sequence[Mapping]) -> dict[str, dict]:
    metrics = [scalar_metrics(entry) for entry in entries]
    keys = list(dict.fromkeys(key for m in metrics for key in m))
    return {key: spread([m.get(key) for m in metrics]) for key in keys}


def aggregate_runs(evaluations: Sequence[Mapping]) -> dict:
    """Mean ± std of every scalar metric over R runs' evaluations, run-level and per sequence.

    Returns {"runs": R, "ddof": 1, "settings": {SETTINGS of the runs}, "metrics": {path: spread},
    "sequences": {name: {path: spread}}} with spread = {"mean", "std", "n", "values"} (see
    ``spread``); "metrics" holds the run-level numbers (pooled over all segments, ``ate.*``,
    ``sequence_mean.*``, ...), "sequences" the union of all runs' sequences, sorted. ValueError for
    no runs or runs evaluated with different settings.
    """
    if not evaluations:
        raise ValueError("no evaluations to aggregate")
    settings = [{key: e.get(key) for key in SETTINGS} for e in evaluations]
    if any(s != settings[0] for s in settings):
        differing = sorted({key for s in settings for key in SETTINGS if s[key] != settings[0][key]})
        raise ValueError(f"runs evaluated with different settings: {', '.join(differing)}")
    names = sorted({name for e in evaluations for name in e.get("sequences", {})})
    return {
        "runs": len(evaluations),
        "ddof": DDOF,
        "settings": settings[0],
        "metrics": _table(evaluations),
        "sequences": {name: _table([e.get("sequences", {}).get(name, {}) for e in evaluations]) for name in names},
    }
