"""KITTI odometry metric: the devkit's published figure on real data, and hand-made exact cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trajectories import straight, yaw

from pipeline.datasets.kitti import write_poses
from pipeline.errors import InputError
from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation import odometry_io
from pipeline.evaluation.results import EvaluationFailure
from pipeline.geometry import pair_targets
from pipeline.references.trivial import constant_velocity, zero_motion


def planar_curve(n: int = 1300, step: float = 0.9) -> np.ndarray:
    """(n, 4, 4) planar drive (x-z plane) with slowly varying heading, about step*n metres."""
    heading = 0.6 * np.sin(np.arange(n) / 150.0)
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, :3, :3] = yaw(heading)
    forward = poses[:, :3, 2]
    poses[1:, :3, 3] = np.cumsum(step * forward[:-1], axis=0)
    return poses


# ---- real data: the devkit's published figure -------------------------------------------------


@pytest.fixture(scope="module")
def orbslam_00(reference):
    folder = reference / "kitti_trajectories"
    return odometry_io.load_pairs(folder / "00_gt.txt", folder / "00_orbslam2.txt")


def test_devkit_mode_reproduces_published_digits(orbslam_00):
    result = km.evaluate_sequences(orbslam_00, mode="devkit")
    assert result.segments == 3283
    assert f"{result.t_err_pct:.4f}" == "0.6997"
    assert f"{result.r_err_deg_per_m:.6f}" == "0.002534"
    assert f"{result.r_err_rad_per_m:.4e}" == "4.4218e-05"
    assert result.sequences["00_gt"].segments == 3283
    assert sum(row.segments for row in result.per_length) == 3283


def test_float64_mode_within_1e4_of_devkit(orbslam_00):
    devkit = km.evaluate_sequences(orbslam_00, mode="devkit")
    clean = km.evaluate_sequences(orbslam_00, mode="float64")
    assert clean.segments == devkit.segments
    for ours, devkits in ((clean.t_err_pct, devkit.t_err_pct), (clean.r_err_deg_per_m, devkit.r_err_deg_per_m),
                          (clean.r_err_rad_per_m, devkit.r_err_rad_per_m)):
        assert ours == pytest.approx(devkits, rel=1e-4)
    assert clean.t_err_pct == pytest.approx(0.6997, rel=1e-4)
    assert clean.r_err_rad_per_m == pytest.approx(4.4218e-5, rel=1e-4)
    assert [r.centre for r in clean.per_length] == [r.centre for r in devkit.per_length]


def test_real_sequences_pool_segments_and_average_sequences(reference):
    folder = reference / "kitti_trajectories"
    pairs = {
        name: odometry_io.load_pairs(folder / f"{name}_gt.txt", folder / f"{name}_vo_example.txt")[f"{name}_gt"]
        for name in ("09", "10")
    }
    result = km.evaluate_sequences(pairs, mode="float64")
    seqs = result.sequences
    n09, n10 = seqs["09"].segments, seqs["10"].segments
    assert n09 > 0 and n10 > 0 and result.segments == n09 + n10
    pooled = (n09 * seqs["09"].t_err_pct + n10 * seqs["10"].t_err_pct) / (n09 + n10)
    assert result.t_err_pct == pytest.approx(pooled, rel=1e-12)
    mean = (seqs["09"].t_err_pct + seqs["10"].t_err_pct) / 2
    assert result.t_err_pct != pytest.approx(mean, rel=1e-6)
    assert result.sequence_mean.sequences == 2
    assert result.sequence_mean.t_err_pct == pytest.approx(mean, rel=1e-12)
    assert result.sequence_mean.r_err_deg_per_m == pytest.approx(
        (seqs["09"].r_err_deg_per_m + seqs["10"].r_err_deg_per_m) / 2, rel=1e-12)


# ---- hand-made exact cases ---------------------------------------------------------------------


@pytest.mark.parametrize("mode", km.MODES)
def test_identity_has_zero_error(mode):
    gt = planar_curve()
    errors = km.segment_errors(gt, gt.copy(), mode)
    assert len(errors) > 100
    # Zero up to the round-off of the 4x4 inverses (the devkit inverts generally too); acos near 1
    # turns a trace 1 ulp under 3 into ~2e-8 rad.
    np.testing.assert_allclose(errors.t_err, 0.0, atol=1e-14)
    np.testing.assert_allclose(errors.r_err, 0.0, atol=1e-9)
    result = km.evaluate_sequences({"00": (gt, gt)}, mode)
    assert result.t_err_pct == pytest.approx(0.0, abs=1e-12)
    assert result.r_err_deg_per_m == pytest.approx(0.0, abs=1e-7)
    assert result.ate_unaligned_rmse_m == 0 and result.rpe_t_rmse_m == pytest.approx(0.0, abs=1e-12)


def test_segment_ends_at_first_frame_strictly_beyond_length():
    errors = km.segment_errors(straight(400), straight(400), "devkit")
    # d_k = k exactly: d_100 = d_0 + 100 is not beyond 100 m, so the 100 m segment from 0 ends at 101.
    first_100 = (errors.first == 0) & (errors.length == 100)
    assert errors.last[first_100].tolist() == [101]
    # Starts every 10th frame; for L the last start a needs a + L + 1 <= 399.
    assert errors.first[errors.length == 200].tolist() == list(range(0, 199, 10))
    assert set(errors.length.tolist()) == {100.0, 200.0, 300.0}


@pytest.mark.parametrize("mode", km.MODES)
def test_constant_scale_error_is_ten_percent_of_displacement(mode):
    gt = planar_curve()
    est = gt.copy()
    est[:, :3, 3] *= 1.1
    errors = km.segment_errors(gt, est, mode)
    chord = np.linalg.norm(gt[errors.last, :3, 3] - gt[errors.first, :3, 3], axis=1)
    tol = 1e-6 if mode == "devkit" else 1e-12
    np.testing.assert_allclose(errors.t_err * errors.length / chord, 0.1, rtol=tol)
    np.testing.assert_allclose(errors.r_err, 0.0, atol=1e-6 if mode == "devkit" else 1e-9)


def test_constant_scale_on_a_straight_line_is_exact():
    # step 0.7 m: a 100 m segment ends 143 frames later (100.1 m), divided by the nominal 100 m.
    gt = straight(1300, 0.7)
    est = gt.copy()
    est[:, :3, 3] *= 1.1
    result = km.evaluate_sequences({"00": (gt, est)})
    row_100 = next(r for r in result.per_length if r.centre == 100)
    assert row_100.t_err_pct == pytest.approx(10.0 * 143 * 0.7 / 100, rel=1e-12)
    assert result.r_err_deg_per_m == pytest.approx(0.0, abs=1e-7)


def test_pure_heading_noise():
    rng = np.random.default_rng(0)
    gt = planar_curve()
    noise = rng.normal(0.0, 0.01, len(gt))
    est = gt.copy()
    est[:, :3, :3] = gt[:, :3, :3] @ yaw(noise)
    errors = km.segment_errors(gt, est, "float64")
    a, b = errors.first, errors.last
    # Planar rotations commute: R_E = Ry(n_a - n_b); t_E = (I - Ry(-n_a)) applied to a horizontal chord.
    np.testing.assert_allclose(errors.r_err * errors.length, np.abs(noise[a] - noise[b]), atol=1e-7)
    chord = np.linalg.norm(gt[b, :3, 3] - gt[a, :3, 3], axis=1)
    np.testing.assert_allclose(errors.t_err * errors.length, 2 * np.abs(np.sin(noise[a] / 2)) * chord, rtol=1e-8)


def test_short_sequence_has_no_result_and_does_not_dilute():
    long, short = planar_curve(), straight(90)
    scaled = long.copy()
    scaled[:, :3, 3] *= 1.05
    both = km.evaluate_sequences({"00": (long, scaled), "01": (short, short)})
    alone = km.evaluate_sequences({"00": (long, scaled)})
    entry = both.sequences["01"]
    assert entry.segments == 0
    assert entry.t_err_pct is None and entry.r_err_deg_per_m is None and entry.r_err_rad_per_m is None
    assert entry.per_length == () and entry.per_speed == ()
    assert both.t_err_pct == alone.t_err_pct and both.segments == alone.segments
    assert odometry_io.evaluation_json(both)["sequences"]["01"]["t_err_pct"] is None
    only_short = km.evaluate_sequences({"01": (short, short)})
    assert only_short.segments == 0 and only_short.t_err_pct is None


@pytest.mark.parametrize(("n_poses", "has_800"), [(821, False), (822, True)])
def test_per_length_rows_need_three_segments(n_poses, has_800):
    gt = straight(n_poses)
    result = km.evaluate_sequences({"00": (gt, gt)}, mode="devkit")
    lengths = [row.centre for row in result.per_length]
    assert lengths == [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0] + ([800.0] if has_800 else [])
    counts = {row.centre: row.segments for row in result.per_length}
    # Starts a = 0, 10, ... with a + L + 1 <= n_poses - 1.
    assert counts[100.0] == len(range(0, n_poses - 101, 10))
    assert result.segments == sum(len(range(0, n_poses - int(L) - 1, 10)) for L in km.LENGTHS_M)


@pytest.mark.parametrize("mode", km.MODES)
def test_per_speed_rows_and_fps(mode):
    gt = straight(1000)  # 1 m a frame: speed = L / (dt (L + 2)), just under 10 m/s at 10 Hz
    est = gt.copy()
    est[:, :3, 3] *= 1.02
    at10 = km.evaluate_sequences({"00": (gt, est)}, mode=mode, fps=10)
    # Every segment has 9.8 <= v < 10 m/s: in the overlapping bins 8 and 10 m/s (|v - s| < 2), no other.
    assert [row.centre for row in at10.per_speed] == pytest.approx([28.8, 36.0])
    assert [row.segments for row in at10.per_speed] == [at10.segments] * 2
    errors = km.segment_errors(gt, est, mode, fps=10)
    np.testing.assert_allclose(errors.speed, errors.length / (0.1 * (errors.last - errors.first + 1)), rtol=1e-6)
    at20 = km.evaluate_sequences({"00": (gt, est)}, mode=mode, fps=20)
    assert [row.centre for row in at20.per_speed] == pytest.approx([64.8, 72.0])
    assert (at20.segments, at20.t_err_pct, at20.r_err_deg_per_m, at20.per_length) == (
        at10.segments, at10.t_err_pct, at10.r_err_deg_per_m, at10.per_length)


def test_secondary_metrics():
    gt = planar_curve()
    shifted = gt.copy()
    shifted[:, :3, 3] += [3.0, 0.0, 4.0]
    result = km.evaluate_sequences({"00": (gt, shifted)})
    assert result.ate_unaligned_rmse_m == pytest.approx(5.0)
    assert result.ate_se3_rmse_m == pytest.approx(0.0, abs=1e-9)
    assert result.rpe_t_rmse_m == pytest.approx(0.0, abs=1e-9)
    assert result.t_err_pct == pytest.approx(0.0, abs=1e-9)  # relative metric ignores the offset
    scaled = gt.copy()
    scaled[:, :3, 3] *= 0.5
    result = km.evaluate_sequences({"00": (gt, scaled)})
    assert result.ate_sim3_rmse_m == pytest.approx(0.0, abs=1e-6)
    assert result.ate_se3_rmse_m > 1.0
    moves = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    assert result.rpe_t_rmse_m == pytest.approx(0.5 * np.sqrt(np.mean(moves**2)))


def test_report_numbers_of_degenerate_fits_are_none():
    """A straight drive (collinear positions) has no unique SE(3)/Sim(3) fit: those ATEs are None, the rest stay."""
    gt = straight(300)
    est = gt.copy()
    est[:, :3, 3] *= 1.1
    result = km.evaluate_sequences({"00": (gt, est)})
    assert result.ate_se3_rmse_m is None and result.ate_sim3_rmse_m is None
    assert result.ate_unaligned_rmse_m == pytest.approx(0.1 * np.sqrt(np.mean(np.arange(300.0) ** 2)), rel=1e-12)
    assert result.rpe_t_rmse_m == pytest.approx(0.1, rel=1e-12)
    with pytest.raises(InputError, match="^sequence 00: se3 alignment on 300 poses is degenerate: collinear"):
        km.evaluate_sequences({"00": (gt, est)}, align="se3")


def test_result_fields_and_table():
    gt = planar_curve()
    result = km.evaluate_sequences({"07": (gt, gt), "03": (straight(50), straight(50))}, mode="devkit")
    written = odometry_io.evaluation_json(result)
    fields = {"mode", "segments", "t_err_pct", "r_err_deg_per_m", "r_err_rad_per_m", "per_length", "per_speed"}
    assert fields <= set(written) and fields - {"mode"} <= set(written["sequences"]["07"])
    assert list(result.sequences) == list(written["sequences"]) == ["03", "07"]
    assert set(written["per_length"][0]) == {"length_m", "segments", "t_err_pct", "r_err_deg_per_m"}
    assert set(written["per_speed"][0]) == {"speed_kmh", "segments", "t_err_pct", "r_err_deg_per_m"}
    lines = odometry_io.format_table(result).splitlines()
    assert lines[0] == ("KITTI odometry: alignment none; mode devkit; 10 Hz, step 1 "
                        "(a segment starts every 10 frames); lengths 100..800 m")
    assert lines[3].split()[:3] == ["03", "0", "-"]
    assert lines[4].split()[:3] == ["07", str(result.segments), "0.0000"]
    assert lines[-3].split()[:3] == ["pooled", str(result.segments), "0.0000"]
    assert lines[-2].split()[:3] == ["seq-mean", "1", "0.0000"]  # 03 has no segment: one sequence averaged
    assert lines[-1].endswith("every number after alignment none")


def test_pose_count_mismatch_and_unmatched_names(tmp_path):
    write_poses(tmp_path / "gt" / "00.txt", straight(20))
    write_poses(tmp_path / "est" / "00.txt", straight(19))
    with pytest.raises(InputError, match=r"est/00.txt: 19 poses, but .*gt/00.txt has 20"):
        odometry_io.load_pairs(tmp_path / "gt", tmp_path / "est")
    write_poses(tmp_path / "est" / "00.txt", straight(20))
    write_poses(tmp_path / "est" / "05.txt", straight(20))
    with pytest.raises(InputError, match="without ground truth.*05"):
        odometry_io.load_pairs(tmp_path / "gt", tmp_path / "est")
    (tmp_path / "est" / "05.txt").unlink()
    pairs = odometry_io.load_pairs(tmp_path / "gt", tmp_path / "est")
    assert list(pairs) == ["00"] and pairs["00"][0].shape == (20, 4, 4)
    with pytest.raises(InputError, match="sequence 00: pose count mismatch: 20 ground-truth poses, 19"):
        km.evaluate_sequences({"00": (straight(20), straight(19))})
    diverged = straight(20)
    diverged[7, 0, 3] = np.nan
    with pytest.raises(InputError, match="estimated poses contain non-finite values .first at pose 7"):
        km.evaluate_sequences({"00": (straight(20), diverged)})
    sheared = straight(20)
    sheared[4, 0, 1] = 0.1
    with pytest.raises(InputError, match="^sequence 00: estimated pose 4 has a non-rigid rotation$"):
        km.evaluate_sequences({"00": (straight(20), sheared)})


def test_evaluation_json_round_trip(tmp_path):
    result = km.evaluate_sequences({"00": (planar_curve(), planar_curve())})
    odometry_io.write_evaluation(tmp_path / "e.json", result)
    assert odometry_io.read_evaluation(tmp_path / "e.json") == result
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(InputError, match="bad.json: not valid JSON"):
        odometry_io.read_evaluation(tmp_path / "bad.json")


def test_an_evaluation_or_its_failure_record_is_read_by_one_reader(tmp_path):
    """read_outcome tells a failure record from an evaluation; the record's bytes are the stage's format;
    read_evaluation refuses a failure record (it holds no numbers)."""
    result = km.evaluate_sequences({"00": (planar_curve(), planar_curve())})
    odometry_io.write_evaluation(tmp_path / "e.json", result)
    odometry_io.write_failure(tmp_path / "f.json", EvaluationFailure("09_d2: too few inliers"))
    assert (tmp_path / "f.json").read_text() == '{\n "failed": true,\n "reason": "09_d2: too few inliers"\n}\n'
    assert odometry_io.read_outcome(tmp_path / "f.json") == EvaluationFailure("09_d2: too few inliers")
    assert odometry_io.read_outcome(tmp_path / "e.json") == odometry_io.read_evaluation(tmp_path / "e.json")
    with pytest.raises(InputError, match="f.json: not a KITTI evaluation"):
        odometry_io.read_evaluation(tmp_path / "f.json")
    with pytest.raises(InputError, match="missing.json: evaluation file not found"):
        odometry_io.read_outcome(tmp_path / "missing.json")


# ---- trivial references ------------------------------------------------------------------------


def test_zero_motion_error_is_the_whole_displacement():
    gt = straight(400)
    est = zero_motion(len(gt), first=gt[0])
    assert est.shape == (400, 4, 4) and np.all(est == gt[0])
    errors = km.segment_errors(gt, est)
    np.testing.assert_allclose(errors.t_err, (errors.length + 1) / errors.length)


def test_constant_velocity_replays_the_mean_motion():
    gt = planar_curve(200)
    gt[:, :3, :3] = yaw(0.01 * np.arange(200))  # constant yaw rate ...
    gt[1:, :3, 3] = np.cumsum(0.9 * gt[:-1, :3, 2], axis=0)  # ... and speed: a circle
    pairs = np.stack([np.arange(199), np.arange(1, 200)], axis=1)
    mean = pair_targets(gt, pairs).mean(axis=0)
    est = constant_velocity(200, mean, first=gt[0])
    assert est.shape == (200, 4, 4)
    np.testing.assert_allclose(est, gt, atol=1e-9)
    np.testing.assert_allclose(constant_velocity(1, mean), np.eye(4)[None])
    assert math.isclose(mean[4], 0.01, rel_tol=1e-9)
