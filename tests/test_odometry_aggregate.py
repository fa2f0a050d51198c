"""Mean ± std over runs (aggregate_runs): known numbers, missing values, settings, real evaluations."""

from __future__ import annotations

import math

import pytest

from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation import odometry_io
from pipeline.evaluation.aggregate import aggregate_runs, scalar_metrics, spread
from pipeline.evaluation.odometry_io import format_aggregate

SETTINGS = {"mode": "float64", "fps": 10.0, "step": 1, "lengths_m": [100.0], "segment_start_every": 10,
            "align": {"method": "none", "frames": None, "origin": False}, "rpe_delta_frames": 1, "rpe_delta_m": 100.0}


def run(t: float, ate: float, seq: dict) -> dict:
    return {**SETTINGS, "average": "pooled", "t_err_pct": t, "segments": 10, "per_length": [{"length_m": 100.0}],
            "ate": {"rmse": ate, "count": 5}, "sequences": seq}


def test_mean_and_sample_std_of_known_numbers():
    runs = [run(1.0, 2.0, {"09": {"t_err_pct": 1.0, "alignment": {"scale": 1.0}}}),
            run(2.0, 4.0, {"09": {"t_err_pct": 3.0}, "10": {"t_err_pct": 5.0}}),
            run(4.0, 6.0, {"09": {"t_err_pct": None}})]
    aggregate = aggregate_runs(runs)
    assert aggregate["runs"] == 3 and aggregate["ddof"] == 1 and aggregate["settings"] == SETTINGS
    t = aggregate["metrics"]["t_err_pct"]
    assert t["mean"] == pytest.approx(7 / 3, rel=1e-15) and t["n"] == 3 and t["values"] == [1.0, 2.0, 4.0]
    assert t["std"] == pytest.approx(math.sqrt(7 / 3), rel=1e-15)  # sum of squares 42/9 over n - 1 = 2
    assert aggregate["metrics"]["ate.rmse"] == {"mean": 4.0, "std": 2.0, "n": 3, "values": [2.0, 4.0, 6.0]}
    assert aggregate["metrics"]["segments"]["std"] == 0.0
    # No lists, strings or settings:
    assert set(aggregate["metrics"]) == {"t_err_pct", "segments", "ate.rmse", "ate.count"}
    # Per sequence: None values and missing sequences are not counted; one value has no std.
    assert aggregate["sequences"]["09"]["t_err_pct"] == {"mean": 2.0, "std": pytest.approx(math.sqrt(2)), "n": 2,
                                                         "values": [1.0, 3.0, None]}
    assert aggregate["sequences"]["10"]["t_err_pct"] == {"mean": 5.0, "std": None, "n": 1, "values": [None, 5.0, None]}
    assert "alignment.scale" not in aggregate["sequences"]["09"]


def test_single_run_and_no_value():
    aggregate = aggregate_runs([run(1.5, 2.0, {})])
    assert aggregate["metrics"]["t_err_pct"] == {"mean": 1.5, "std": None, "n": 1, "values": [1.5]}
    assert spread([None, None]) == {"mean": None, "std": None, "n": 0, "values": [None, None]}


def test_bad_runs():
    with pytest.raises(ValueError, match="no evaluations"):
        aggregate_runs([])
    other = {**run(1.0, 1.0, {}), "step": 2, "mode": "devkit"}
    with pytest.raises(ValueError, match="^runs evaluated with different settings: mode, step$"):
        aggregate_runs([run(1.0, 1.0, {}), other])


def test_scalar_metrics_paths():
    assert scalar_metrics({"a": 1, "b": {"c": 2.5, "d": None, "e": "text", "f": [1, 2]}, "g": True, "fps": 10.0}) == {
        "a": 1, "b.c": 2.5, "b.d": None}


def test_real_runs(reference):
    folder = reference / "kitti_trajectories"
    evaluations = [km.evaluate_sequences(odometry_io.load_pairs(folder / "00_gt.txt", folder / f"00_{name}.txt"), mode="devkit")
                   for name in ("orbslam2", "sptam")]
    aggregate = aggregate_runs(evaluations)
    t = aggregate["metrics"]["t_err_pct"]
    assert f"{t['values'][0]:.4f}" == "0.6997" and t["n"] == 2
    assert t["mean"] == pytest.approx(sum(t["values"]) / 2, rel=1e-15)
    assert t["std"] == pytest.approx(abs(t["values"][0] - t["values"][1]) / math.sqrt(2), rel=1e-12)
    assert aggregate["sequences"]["00_gt"]["ate.rmse"]["values"] == [e["ate"]["rmse"] for e in evaluations]
    assert "rpe.metres.r.median" in aggregate["metrics"] and "sequence_mean.t_err_pct" in aggregate["metrics"]
    lines = format_aggregate(aggregate).splitlines()
    assert lines[0].startswith("mean ± std over 2 runs (sample std, ddof 1); alignment none; mode devkit")
    assert lines[3].split()[:4] == ["00_gt", f"{t['mean']:.4f}", "±", f"{t['std']:.4f}"]
    assert lines[-2].split()[0] == "pooled" and lines[-1].split()[0] == "seq-mean"
