"""Options of the odometry evaluation on hand-made trajectories: alignment, frame step, lengths, rates."""

from __future__ import annotations

import numpy as np
import pytest
from trajectories import straight, yaw

from pipeline.errors import InputError
from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation.results import Alignment, Errors, Settings
from pipeline.evaluation.trajectory import align_trajectory


def curve(n: int = 1300, step: float = 0.9) -> np.ndarray:
    """(n, 4, 4) drive with slowly varying heading and a little climb (positions span 3-D)."""
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    poses[:, :3, :3] = yaw(0.6 * np.sin(np.arange(n) / 150.0))
    poses[1:, :3, 3] = np.cumsum(step * poses[:-1, :3, 2], axis=0)
    poses[:, 1, 3] = 2.0 * np.sin(np.arange(n) / 200.0)
    return poses


def similarity(poses: np.ndarray, scale: float, angle: float, shift: np.ndarray) -> np.ndarray:
    """[R R_i | s R p_i + t] with R a yaw by `angle`."""
    rot = yaw(np.array(angle))
    out = poses.copy()
    out[:, :3, :3] = rot @ poses[:, :3, :3]
    out[:, :3, 3] = scale * poses[:, :3, 3] @ rot.T + shift
    return out


# ---- alignment ---------------------------------------------------------------------------------


def test_scale_alignment_recovers_a_trajectory_scaled_by_2_5():
    gt = curve()
    est = gt.copy()
    est[:, :3, 3] *= 2.5  # a monocular method's arbitrary scale
    raw = km.evaluate_sequences({"00": (gt, est)})
    assert raw.t_err_pct > 100.0  # 1.5 times each segment's chord
    result = km.evaluate_sequences({"00": (gt, est)}, align="scale")
    assert result.sequences["00"].alignment.scale == pytest.approx(0.4, rel=1e-12)
    assert result.t_err_pct == pytest.approx(0.0, abs=1e-10)
    assert result.ate.rmse == pytest.approx(0.0, abs=1e-9)
    assert result.rpe.frames.t.max == pytest.approx(0.0, abs=1e-9)


def test_sim3_alignment_undoes_a_similarity():
    gt = curve()
    est = similarity(gt, 0.7, 0.3, np.array([5.0, -2.0, 40.0]))
    moved, found = align_trajectory(gt, est, "sim3")
    np.testing.assert_allclose(moved, gt, atol=1e-9)
    assert found.scale == pytest.approx(1 / 0.7, rel=1e-12)
    np.testing.assert_allclose(found.rotation, yaw(np.array(-0.3)), atol=1e-12)
    np.testing.assert_allclose(found.apply(est), moved, atol=1e-12)
    se3 = km.evaluate_sequences({"00": (gt, est)}, align="se3")
    assert se3.ate.rmse > 10.0 and se3.t_err_pct > 20.0  # a rigid fit leaves the 0.7 scale
    assert km.evaluate_sequences({"00": (gt, est)}, align="sim3").ate.rmse == pytest.approx(0.0, abs=1e-9)


def test_align_frames_fits_the_first_poses_only():
    gt = curve()
    est = gt.copy()
    est[200:, :3, 3] += [0.0, 0.0, 30.0]  # a jump after frame 200
    first = km.evaluate_sequences({"00": (gt, est)}, align="se3", align_frames=200)
    np.testing.assert_allclose(first.sequences["00"].alignment.translation, 0.0, atol=1e-9)
    assert first.ate.max == pytest.approx(30.0, rel=1e-9) and first.ate.median == pytest.approx(30.0)
    assert km.evaluate_sequences({"00": (gt, est)}, align="se3").ate.max < 30.0


def test_origin_alignment_moves_the_first_pose_onto_the_ground_truth():
    gt = curve()
    est = similarity(gt, 1.0, 0.5, np.array([3.0, 0.0, 4.0]))
    result = km.evaluate_sequences({"00": (gt, est)}, align_origin=True)
    assert result.settings.align == Alignment("none", None, True)
    assert result.ate.rmse == pytest.approx(0.0, abs=1e-9)
    assert km.evaluate_sequences({"00": (gt, est)}).ate.rmse > 100.0


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"align": "affine"}, "unknown alignment 'affine'"),
    ({"align": "se3", "align_origin": True}, "origin alignment cannot follow se3"),
    ({"align_frames": 10}, "align frames given without an alignment"),
    ({"step": 0}, "step must be at least 1, got 0"),
    ({"lengths": [10.0, -5.0]}, r"segment lengths must be positive metres, got \[10.0, -5.0\]"),
    ({"mode": "float16"}, "unknown metric mode 'float16'"),
])
def test_bad_arguments_are_value_errors(kwargs, message):
    gt = curve(300)
    with pytest.raises(ValueError, match=message):
        km.evaluate_sequences({"00": (gt, gt)}, **kwargs)


def test_degenerate_alignment_names_the_sequence():
    gt = curve(300)
    est = np.repeat(gt[:1], 300, axis=0)  # zero motion: every position the same
    with pytest.raises(InputError, match="^sequence 07: sim3 alignment on 300 poses is degenerate"):
        km.evaluate_sequences({"07": (gt, est)}, align="sim3")
    result = km.evaluate_sequences({"07": (gt, est)})  # no alignment asked: the report's fits are None
    assert result.ate_se3_rmse_m is None and result.ate_unaligned_rmse_m > 0


# ---- frame step, lengths, rates ----------------------------------------------------------------


def test_step_2_starts_a_segment_every_5_kept_frames():
    full = straight(1000)  # 1 m a frame at 10 Hz
    kept = full[::2]  # d2: 500 poses, 2 m a kept frame
    at_full = km.segment_errors(full, full)
    at_step = km.segment_errors(kept, kept, step=2)
    assert km.start_spacing(1) == 10 and km.start_spacing(2) == 5 and km.start_spacing(3) == 3
    assert km.start_spacing(20) == 1
    # Starts every 5 kept frames = every 10 frames of the recording: the devkit's own start frames.
    assert sorted(set((2 * at_step.first).tolist())) == list(range(0, 900, 10))
    for length in km.LENGTHS_M:
        assert (at_step.length == length).sum() == (at_full.length == length).sum()
    assert len(at_step) == len(at_full) == 440
    # The old call (fps / step, starts every 10 kept frames) had half the segments.
    assert len(km.segment_errors(kept, kept, fps=5.0)) == 220
    # Speed: L / ((step / fps) (b - a + 1)); a 100 m segment spans 51 kept intervals, 52 frames.
    first_100 = (at_step.first == 0) & (at_step.length == 100)
    assert at_step.last[first_100].tolist() == [51]
    assert at_step.speed[first_100][0] == pytest.approx(100 / (0.2 * 52), rel=1e-15)
    result = km.evaluate_sequences({"00": (kept, kept)}, step=2)
    assert result.settings.step == 2 and result.settings.segment_start_every == 5 and result.segments == 440


def test_speed_uses_fps_and_step():
    gt = straight(2000, 0.5)
    at_10 = km.segment_errors(gt, gt, fps=10.0, step=2)
    at_20 = km.segment_errors(gt, gt, fps=20.0, step=2)  # the same segments, half the seconds a frame
    np.testing.assert_array_equal(at_10.first, at_20.first)
    np.testing.assert_allclose(at_20.speed, 2 * at_10.speed, rtol=1e-15)
    np.testing.assert_allclose(at_10.speed, at_10.length / (0.2 * (at_10.last - at_10.first + 1)), rtol=1e-15)


def test_short_sequence_lengths():
    gt = straight(120)  # 119 m: no 100 m segment ends inside it
    est = gt.copy()
    est[:, :3, 3] *= 1.05
    devkit = km.evaluate_sequences({"01": (gt, est)})
    assert devkit.segments == 2 and devkit.per_length == ()
    short = km.evaluate_sequences({"01": (gt, est)}, lengths=(10, 20, 40))
    assert short.settings.lengths_m == (10.0, 20.0, 40.0)
    assert [row.centre for row in short.per_length] == [10.0, 20.0, 40.0]
    # Starts 0, 10, ..., 110; a segment of L ends at a + L + 1 <= 119.
    counts = {row.centre: row.segments for row in short.per_length}
    assert counts == {10.0: 11, 20.0: 10, 40.0: 8}
    row_10 = short.per_length[0]
    assert row_10.t_err_pct == pytest.approx(5.0 * 11 / 10, rel=1e-12)  # 11 m travelled, 5 % of it, over 10 m


def test_settings_recorded():
    gt = curve(400)
    result = km.evaluate_sequences({"00": (gt, gt)}, mode="devkit", fps=20.0, step=2, lengths=[50, 100],
                                   align="scale", align_frames=100, align_origin=True, rpe_delta_frames=5,
                                   rpe_delta_m=20.0)
    assert result.settings == Settings(mode="devkit", fps=20.0, step=2, lengths_m=(50.0, 100.0), segment_start_every=5,
                                       align=Alignment("scale", 100, True), rpe_delta_frames=5, rpe_delta_m=20.0)
    assert result.rpe.frames.t.count == len(range(0, 400, 5)) - 1


def test_positional_call_and_one_sequence():
    """Callers pass (pairs, mode=, fps=); one sequence's errors are the pooled ones."""
    gt = curve()
    est = gt.copy()
    est[:, :3, 3] *= 1.03
    result = km.evaluate_sequences({"09": (gt, est)}, mode="devkit", fps=10.0)
    sequence = result.sequences["09"]
    assert isinstance(sequence, Errors) and sequence.per_length == result.per_length
    assert (sequence.t_err_pct, sequence.ate, sequence.ate_sim3_rmse_m) == (result.t_err_pct, result.ate,
                                                                            result.ate_sim3_rmse_m)
    assert 2.5 < result.t_err_pct < 3.0  # 3 % of each chord, a little under its length
    assert result.ate_sim3_rmse_m == pytest.approx(0.0, abs=1e-6)
