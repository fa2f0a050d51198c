"""Mean ± std over runs (aggregate_runs): known numbers, missing values, settings, real evaluations."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from trajectories import drive

from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation import odometry_io
from pipeline.evaluation.aggregate import aggregate_runs, scalar_metrics, spread
from pipeline.evaluation.odometry_io import format_aggregate
from pipeline.evaluation.results import Evaluation, RelativeErrors, SequenceMean, Spread
from pipeline.evaluation.trajectory import Statistics


@pytest.fixture(scope="module")
def base() -> Evaluation:
    gt = drive(400)
    return km.evaluate_sequences({"09": (gt, gt), "10": (gt[:200], gt[:200])})


def run(base: Evaluation, t: float, ate: float, sequences: dict[str, float | None]) -> Evaluation:
    """`base` with pooled t and ATE RMSE, and the sequences named with their t."""
    return replace(base, t_err_pct=t, ate=replace(base.ate, rmse=ate),
                   sequences={name: replace(base.sequences[name], t_err_pct=v) for name, v in sequences.items()})


def test_mean_and_sample_std_of_known_numbers(base):
    runs = [run(base, 1.0, 2.0, {"09": 1.0}), run(base, 2.0, 4.0, {"09": 3.0, "10": 5.0}),
            run(base, 4.0, 6.0, {"09": None})]
    aggregate = aggregate_runs(runs)
    assert aggregate.runs == 3 and aggregate.ddof == 1 and aggregate.settings == base.settings
    t = aggregate.metrics["t_err_pct"]
    assert t.mean == pytest.approx(7 / 3, rel=1e-15) and t.n == 3 and t.values == (1.0, 2.0, 4.0)
    assert t.std == pytest.approx(math.sqrt(7 / 3), rel=1e-15)  # sum of squares 42/9 over n - 1 = 2
    assert aggregate.metrics["ate.rmse"] == Spread(4.0, 2.0, 3, (2.0, 4.0, 6.0))
    assert aggregate.metrics["segments"].std == 0.0
    # Numbers only, by dotted path: no rows, settings, sequences or the count behind the sequence mean.
    paths = set(aggregate.metrics)
    assert {"ate.count", "rpe.metres.r.median", "ate_sim3_rmse_m", "sequence_mean.t_err_pct"} <= paths
    assert not {path for path in paths if path.startswith(("per_", "settings", "sequences", "mode", "fps"))}
    assert "sequence_mean.sequences" not in paths
    # Per sequence: None values and missing sequences are not counted; one value has no std.
    assert aggregate.sequences["09"]["t_err_pct"] == Spread(2.0, pytest.approx(math.sqrt(2)), 2, (1.0, 3.0, None))
    assert aggregate.sequences["10"]["t_err_pct"] == Spread(5.0, None, 1, (None, 5.0, None))
    assert "projected_rotations" in aggregate.sequences["09"] and "alignment.scale" not in aggregate.sequences["09"]


def test_single_run_and_no_value(base):
    aggregate = aggregate_runs([run(base, 1.5, 2.0, {})])
    assert aggregate.metrics["t_err_pct"] == Spread(1.5, None, 1, (1.5,)) and aggregate.sequences == {}
    assert spread([None, None]) == Spread(None, None, 0, (None, None))


def test_bad_runs(base):
    with pytest.raises(ValueError, match="no evaluations"):
        aggregate_runs([])
    other = replace(base, settings=replace(base.settings, step=2, mode="devkit"))
    with pytest.raises(ValueError, match="^runs evaluated with different settings: mode, step$"):
        aggregate_runs([base, other])


def test_scalar_metrics_paths():
    assert scalar_metrics(SequenceMean(2, 1.0, None, 0.5)) == {"t_err_pct": 1.0, "r_err_deg_per_m": None,
                                                               "r_err_rad_per_m": 0.5}
    values = (3, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    statistics = Statistics(*values)
    names = ("count", "rmse", "mean", "median", "std", "min", "max")
    assert scalar_metrics(RelativeErrors(statistics, statistics), "rpe.") == {
        f"rpe.{part}.{name}": value for part in "tr" for name, value in zip(names, values)}


def test_real_runs(reference):
    folder = reference / "kitti_trajectories"
    evaluations = [km.evaluate_sequences(odometry_io.load_pairs(folder / "00_gt.txt", folder / f"00_{name}.txt"), mode="devkit")
                   for name in ("orbslam2", "sptam")]
    aggregate = aggregate_runs(evaluations)
    t = aggregate.metrics["t_err_pct"]
    assert f"{t.values[0]:.4f}" == "0.6997" and t.n == 2
    assert t.mean == pytest.approx(sum(t.values) / 2, rel=1e-15)
    assert t.std == pytest.approx(abs(t.values[0] - t.values[1]) / math.sqrt(2), rel=1e-12)
    assert aggregate.sequences["00_gt"]["ate.rmse"].values == tuple(e.ate.rmse for e in evaluations)
    assert "rpe.metres.r.median" in aggregate.metrics and "sequence_mean.t_err_pct" in aggregate.metrics
    lines = format_aggregate(aggregate).splitlines()
    assert lines[0].startswith("mean ± std over 2 runs (sample std, ddof 1); alignment none; mode devkit")
    assert lines[3].split()[:4] == ["00_gt", f"{t.mean:.4f}", "±", f"{t.std:.4f}"]
    assert lines[-2].split()[0] == "pooled" and lines[-1].split()[0] == "seq-mean"
