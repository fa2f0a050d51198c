"""Alignment, ATE and RPE equal evo's own API on the shared real ORB-SLAM2 trajectory of KITTI 00."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from evo.core import geometry, metrics
from evo.core.metrics import PoseRelation, Unit
from evo.tools import file_interface

from pipeline.errors import InputError
from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation.odometry_io import load_pairs
from pipeline.evaluation.results import Alignment
from pipeline.evaluation.trajectory import ALIGNMENTS, align_trajectory, rpe_errors

EVO_STATISTICS = ("rmse", "mean", "median", "std", "min", "max")


@pytest.fixture(scope="module")
def files(reference):
    folder = reference / "kitti_trajectories"
    return folder / "00_gt.txt", folder / "00_orbslam2.txt"


@pytest.fixture(scope="module")
def pairs(files):
    return load_pairs(*files)


@pytest.fixture(scope="module")
def evo_paths(files):
    return tuple(file_interface.read_kitti_poses_file(str(path)) for path in files)


@pytest.fixture(scope="module")
def results(pairs):
    return {method: km.evaluate_sequences(pairs, align=method) for method in ALIGNMENTS}


@pytest.fixture(scope="module")
def evo_frame_rotation_rpe(evo_paths) -> dict:
    """evo's rotation RPE of consecutive frames (4.6 s: one so3_log per pair), computed once: an
    alignment moves every pose by the same rotation R_a, and (R_a R_i)^T (R_a R_j) = R_i^T R_j."""
    return evo_statistics(metrics.RPE(PoseRelation.rotation_angle_deg, 1, Unit.frames, pairs_from_reference=True),
                          evo_paths)


def evo_aligned(evo_paths, method: str, n: int = -1, origin: bool = False):
    """evo's own alignment, as evo_ape/evo_rpe do it (--align, --correct_scale, --n_to_align, --align_origin)."""
    gt, est = evo_paths
    est = copy.deepcopy(est)
    if method != "none":
        est.align(gt, correct_scale=method in ("scale", "sim3"), correct_only_scale=method == "scale", n=n)
    if origin:
        est.align_origin(gt)
    return gt, est


def evo_statistics(metric, data) -> dict:
    metric.process_data(data)
    return metric.get_all_statistics()


@pytest.mark.parametrize("method", ALIGNMENTS)
def test_ate_and_rpe_equal_evo(results, evo_paths, evo_frame_rotation_rpe, method):
    data = evo_aligned(evo_paths, method)
    ours = results[method].sequences["00_gt"]
    ape = evo_statistics(metrics.APE(PoseRelation.translation_part), data)
    assert ours.ate.count == 4541
    for key in EVO_STATISTICS:
        assert getattr(ours.ate, key) == pytest.approx(ape[key], abs=1e-9)
    for block, delta, unit in ((ours.rpe.frames, 1, Unit.frames), (ours.rpe.metres, 100.0, Unit.meters)):
        for part, relation in ((block.t, PoseRelation.translation_part), (block.r, PoseRelation.rotation_angle_deg)):
            if (relation, unit) == (PoseRelation.rotation_angle_deg, Unit.frames):
                rpe = evo_frame_rotation_rpe
            else:
                rpe = evo_statistics(metrics.RPE(relation, delta, unit, pairs_from_reference=True), data)
            for key in EVO_STATISTICS:
                assert getattr(part, key) == pytest.approx(rpe[key], abs=1e-9), (delta, relation, key)
    assert ours.rpe.frames.t.count == 4540 and ours.rpe.metres.t.count == 37
    # One sequence: the pooled numbers are the sequence's.
    assert results[method].ate == ours.ate and results[method].rpe == ours.rpe


def test_measured_values(results):
    """The numbers quoted in the README (Evaluating your own trajectories)."""
    none, sim3 = results["none"], results["sim3"]
    assert none.ate.rmse == pytest.approx(7.790289, abs=1e-6)
    assert sim3.ate.rmse == pytest.approx(0.937709, abs=1e-6)
    assert results["se3"].ate.rmse == pytest.approx(1.303450, abs=1e-6)
    assert none.rpe.frames.t.rmse == pytest.approx(0.028120, abs=1e-6)
    assert none.rpe.metres.r.rmse == pytest.approx(0.809711, abs=1e-6)
    assert sim3.sequences["00_gt"].alignment.scale == pytest.approx(1.004698, abs=1e-6)


def test_alignment_is_evos_umeyama(results, pairs):
    gt, est = pairs["00_gt"]
    rot, trans, scale = geometry.umeyama_alignment(est[:, :3, 3].T, gt[:, :3, 3].T, with_scale=True)
    sim3 = results["sim3"].sequences["00_gt"].alignment
    np.testing.assert_allclose(sim3.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(sim3.translation, trans, atol=1e-9)
    assert sim3.scale == pytest.approx(scale, rel=1e-12)
    only_scale = results["scale"].sequences["00_gt"].alignment
    assert only_scale.scale == pytest.approx(scale, rel=1e-12)
    assert only_scale.rotation.tolist() == np.eye(3).tolist() and only_scale.translation.tolist() == [0.0, 0.0, 0.0]
    assert results["se3"].sequences["00_gt"].alignment.scale == 1.0
    assert results["none"].sequences["00_gt"].alignment.scale == 1.0
    assert results["sim3"].settings.align == Alignment("sim3", None, False)


@pytest.mark.parametrize(("method", "frames", "origin"), [("sim3", 200, False), ("se3", 50, False),
                                                          ("scale", None, True), ("none", None, True)])
def test_aligned_poses_equal_evo(pairs, evo_paths, method, frames, origin):
    gt, est = pairs["00_gt"]
    moved, similarity = align_trajectory(gt, est, method, frames, origin)
    _, evo_est = evo_aligned(evo_paths, method, n=frames or -1, origin=origin)
    np.testing.assert_allclose(moved, np.asarray(evo_est.poses_se3), atol=1e-9)
    if origin:  # up to the file's 1e-7 non-orthonormality (evo inverts by transposing)
        np.testing.assert_allclose(moved[0], gt[0], atol=1e-6)


def test_align_frames_recorded_and_equal_evo(pairs, evo_paths):
    result = km.evaluate_sequences(pairs, align="sim3", align_frames=200)
    assert result.settings.align == Alignment("sim3", 200, False)
    ape = evo_statistics(metrics.APE(PoseRelation.translation_part), evo_aligned(evo_paths, "sim3", n=200))
    assert result.ate.rmse == pytest.approx(ape["rmse"], abs=1e-9)
    with pytest.raises(InputError, match="^sequence 00_gt: align frames 5000 is not within the 4541 poses$"):
        km.evaluate_sequences(pairs, align="sim3", align_frames=5000)


def test_kitti_metric_after_alignment(results):
    """Relative poses ignore a rigid motion of the whole estimate, not its scale: t/r move only with scale."""
    none = results["none"]
    assert f"{none.t_err_pct:.4f}" == "0.6997" and none.segments == 3283
    assert results["se3"].t_err_pct == pytest.approx(none.t_err_pct, rel=1e-9)
    assert results["se3"].r_err_rad_per_m == pytest.approx(none.r_err_rad_per_m, rel=1e-9)
    assert results["sim3"].t_err_pct == pytest.approx(results["scale"].t_err_pct, rel=1e-9)
    assert results["sim3"].t_err_pct == pytest.approx(0.627708, abs=1e-6)


def test_report_fields_equal_evo(results, evo_paths, evo_frame_rotation_rpe):
    """The report's fixed numbers come from the estimate as given, whatever the alignment asked for."""
    evo_rmse = {align: evo_statistics(metrics.APE(PoseRelation.translation_part), evo_aligned(evo_paths, align))["rmse"]
                for align in ("none", "se3", "sim3")}
    evo_rmse[PoseRelation.translation_part] = evo_statistics(
        metrics.RPE(PoseRelation.translation_part, 1, Unit.frames), evo_paths)["rmse"]
    evo_rmse[PoseRelation.rotation_angle_deg] = evo_frame_rotation_rpe["rmse"]  # 1 frame: the same pairs
    for method in ALIGNMENTS:
        result = results[method]
        for ours, key in ((result.ate_unaligned_rmse_m, "none"), (result.ate_se3_rmse_m, "se3"),
                          (result.ate_sim3_rmse_m, "sim3"), (result.rpe_t_rmse_m, PoseRelation.translation_part),
                          (result.rpe_r_rmse_deg, PoseRelation.rotation_angle_deg)):
            assert ours == pytest.approx(evo_rmse[key], abs=1e-9), (method, key)


def test_tum_files_read_by_evo(files, pairs, tmp_path, reference):
    times = np.loadtxt(reference / "kitti_trajectories" / "00_times.txt")
    tum = {}
    for role, path in zip(("gt", "est"), files):
        trajectory = file_interface.read_kitti_poses_file(str(path))
        stamped = file_interface.PoseTrajectory3D(poses_se3=trajectory.poses_se3, timestamps=times)
        tum[role] = tmp_path / f"00_{role}.tum.txt"
        file_interface.write_tum_trajectory_file(str(tum[role]), stamped)
    from_tum = load_pairs(tum["gt"], tum["est"])["00_gt.tum"]
    # Quaternions hold exact rotations; the files' rotations are orthonormal to about 1e-7.
    np.testing.assert_allclose(from_tum[1], pairs["00_gt"][1], atol=1e-6)
    assert km.evaluate_sequences({"00": from_tum}).t_err_pct == pytest.approx(0.6997, abs=5e-5)
    lines = tum["est"].read_text().splitlines()
    shifted = lines[3].split()
    shifted[0] = f"{float(shifted[0]) + 0.05:.6f}"
    tum["est"].write_text("\n".join([*lines[:3], " ".join(shifted), *lines[4:]]) + "\n")
    with pytest.raises(InputError, match=rf"^{tum['est']}: pose 3 has timestamp .* s, but {tum['gt']} has .* s "
                                         r"\(poses are matched by index\)$"):
        load_pairs(tum["gt"], tum["est"])


def test_rpe_rotation_angles_equal_evos_per_matrix_loop(pairs):
    """The RPE's rotation angles, taken for all pairs at once, are evo's own so3_log_angle of each pair."""
    from evo.core import lie_algebra

    from pipeline.evaluation.trajectory import _path

    gt, est = pairs["00_gt"]
    _, ours = rpe_errors(gt[:300], est[:300], 1, "frames")
    rpe = metrics.RPE(PoseRelation.translation_part, 1, Unit.frames, pairs_from_reference=True)
    rpe.process_data((_path(gt[:300]), _path(est[:300])))
    theirs = [abs(lie_algebra.so3_log_angle(e[:3, :3], degrees=True)) for e in rpe.E]
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)
    assert len(ours) == 299 and ours.max() > 0.01
