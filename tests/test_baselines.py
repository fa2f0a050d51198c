"""Monocular geometric VO baseline: real KITTI frames (gt and road-plane scale), failure policy, road fit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.datasets.kitti import open_sequence
from pipeline.errors import InputError
from pipeline.evaluation.kitti_metric import relative_pose_errors
from pipeline.geometry import relative_pose
from pipeline.references.geometric import VoOptions, iter_images, run_mono_vo, run_variant
from pipeline.references.groundplane import (
    GroundOptions,
    RoadPitch,
    fit_plane,
    fit_road_height,
    ground_scale,
    normal_pitch_deg,
    road_normal,
)


@pytest.fixture(scope="module")
def kitti(reference: Path):
    root = reference / "kitti_mini"
    if not root.is_dir():
        pytest.skip("kitti_mini reference data is not present")
    return open_sequence(root, "00", "image_0")


def path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def heading_deg(poses: np.ndarray) -> np.ndarray:
    """Yaw of the camera's forward axis in the world x-z plane, degrees."""
    return np.degrees(np.arctan2(poses[:, 0, 2], poses[:, 2, 2]))


def test_kitti_gt_scale_rotation_and_shape(kitti):
    frames = list(range(0, 90, 2))  # d2: 45 frames, 78 m
    result = run_variant(kitti, frames, scale="gt")
    gt = kitti.poses[frames]
    assert not result.failed and result.reason == ""
    assert result.poses.shape == (45, 4, 4)
    np.testing.assert_allclose(result.poses[0], gt[0])
    assert result.stats["failed_pairs"] == 0 and result.stats["pairs"] == 44
    _, rot_err = relative_pose_errors(gt, result.poses)
    assert np.median(rot_err) < 0.2 and rot_err.max() < 1.0  # degrees per frame pair
    # Step lengths are the ground truth's, so only direction errors move the end point.
    assert path_length(result.poses) == pytest.approx(path_length(gt), rel=1e-6)
    end_error = np.linalg.norm(result.poses[-1, :3, 3] - gt[-1, :3, 3])
    assert end_error < 0.05 * path_length(gt)
    assert abs(heading_deg(result.poses)[-1] - heading_deg(gt)[-1]) < 2.0


def test_kitti_ground_plane_scale(kitti):
    frames = list(range(50))  # d1, 42 m
    result = run_variant(kitti, frames, scale="ground", camera_height=1.65)
    gt = kitti.poses[frames]
    assert not result.failed
    assert result.poses.shape == (50, 4, 4)
    np.testing.assert_allclose(result.poses[0], gt[0])  # only the start pose comes from the ground truth
    ratio = path_length(result.poses) / path_length(gt)
    assert 0.85 < ratio < 1.15
    steps_gt = np.linalg.norm(relative_pose(gt[:-1], gt[1:])[:, :3, 3], axis=1)
    assert np.median(np.array(result.stats["scales"]) / steps_gt) == pytest.approx(1.0, abs=0.1)
    assert result.stats["scale_fallbacks"] < 0.3 * result.stats["pairs"]


def test_single_bad_frame_is_held_not_failed(kitti):
    frames = list(range(0, 40, 2))
    images = list(iter_images(kitti.image_paths[i] for i in frames))
    images[10] = np.zeros_like(images[10])  # one dropped frame: pairs 9->10 and 10->11 fail
    options = VoOptions(max_failed_fraction=0.15)  # the default 5 % would fail 2 of 19 pairs
    result = run_mono_vo(images, kitti.camera[:, :3], scale="gt", gt_poses=kitti.poses[frames], options=options)
    assert not result.failed
    assert result.stats["failed_pairs"] == 2 and result.stats["longest_failed_run"] == 2
    assert result.poses.shape == (20, 4, 4)
    # Held at constant velocity with the gt step length: the end stays close to the truth.
    end_error = np.linalg.norm(result.poses[-1, :3, 3] - kitti.poses[frames[-1], :3, 3])
    assert end_error < 0.05 * path_length(kitti.poses[frames])


def test_standing_still_gives_identity_motion(kitti):
    frames = list(range(0, 12, 2)) + [10] * 4 + list(range(12, 20, 2))
    images = iter_images(kitti.image_paths[i] for i in frames)
    result = run_mono_vo(images, kitti.camera[:, :3], scale="ground")
    assert not result.failed
    assert result.stats["static_pairs"] == 4
    for k in range(6, 10):
        np.testing.assert_array_equal(result.poses[k], result.poses[5])
    assert np.linalg.norm(result.poses[-1, :3, 3] - result.poses[5, :3, 3]) > 3.0  # moves on afterwards


@pytest.fixture(scope="module")
def stop_and_creep() -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """A rendered drive at the quick world's native 372x113: cruising at 1 m a frame, braking to a stop,
    8 frames standing, 15 creeping at 2-25 cm a frame, pulling away: (RGB frames, K, gt poses (60, 4, 4))."""
    from scipy.spatial.transform import Rotation, Slerp

    from pipeline.datasets.synthetic.dataset import calibration, sequence_rng
    from pipeline.datasets.synthetic.motion import generate_trajectory
    from pipeline.datasets.synthetic.render import render_frame
    from pipeline.datasets.synthetic.scene import build_scene
    from pipeline.geometry import invert

    rng = sequence_rng(0, "creep")
    drive = generate_trajectory(300, rng, style=1)
    scene = build_scene(drive, rng)
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(drive.poses[:, :3, 3], axis=0), axis=1))]
    moving = np.r_[True, np.diff(arc) > 1e-6]
    arc, poses = arc[moving], drive.poses[moving]
    steps = [1.0] * 12 + [*np.linspace(0.9, 0.1, 6)] + [0.0] * 8 + [*np.linspace(0.02, 0.25, 15)] + \
            [*np.linspace(0.35, 1.0, 8)] + [1.0] * 10
    at = 20.0 + np.r_[0, np.cumsum(steps)]  # metres along the drive's path
    retimed = np.tile(np.eye(4), (len(at), 1, 1))
    retimed[:, :3, :3] = Slerp(arc, Rotation.from_matrix(poses[:, :3, :3]))(at).as_matrix()
    retimed[:, :3, 3] = np.stack([np.interp(at, arc, poses[:, k, 3]) for k in range(3)], axis=1)
    K = calibration(372, 113)["P2"][:, :3]
    return [render_frame(scene, pose, K, 372, 113)[0] for pose in retimed], K, invert(retimed[0]) @ retimed


def test_stops_and_creeping_keep_the_metric_scale(stop_and_creep):
    """Through a stop and a creep the road scale holds: no failure, the stop is identity motion, the path
    within 8 % of its length and the end within 8 % (measured on the world with shadows, trees and a clipping
    sensor: 5.7 % and 6.1 %; before them 2.7 % and 4.1 %; the same drive with smoothed auto-exposure 10.3 %,
    without shadows 7.3 %: the road scale of 60 frames is good to about that; the free-plane scale of
    2217643 and before held 0.89 m a frame through the creep: path 1.28 x, end 8.1 m off of 32.4 m)."""
    images, K, gt = stop_and_creep
    result = run_mono_vo(images, K, scale="ground")
    assert not result.failed and result.stats["failed_pairs"] == 0
    assert result.stats["static_pairs"] >= 8  # the stop, and the slowest creep (under 0.5 px of median flow)
    for k in range(19, 27):  # frames 18..26 stand
        np.testing.assert_array_equal(result.poses[k], result.poses[18])
    assert path_length(result.poses) / path_length(gt) == pytest.approx(1.0, abs=0.08)
    assert np.linalg.norm(result.poses[-1, :3, 3] - gt[-1, :3, 3]) < 0.08 * path_length(gt)


def test_too_many_bad_frames_fail(kitti):
    real = list(iter_images(kitti.image_paths[:4]))
    black = np.zeros_like(real[0])
    run = run_mono_vo(real + [black] * 8, kitti.camera[:, :3], options=VoOptions(max_failed_run=5))
    assert run.failed and run.poses is None
    assert run.reason == "tracking lost for more than 5 consecutive frames at frame 9: too few tracked features (0 < 30)"
    share = run_mono_vo(real[:3] + [black] + real[3:], kitti.camera[:, :3])  # 2 held pairs of 4
    assert share.failed and share.reason == "2 of 4 frame pairs failed (> 5%): too few tracked features (0 < 30)"
    assert share.stats["longest_failed_run"] == 2


def test_identical_and_black_frames_fail(kitti):
    frame = next(iter_images(kitti.image_paths[:1]))
    identical = run_mono_vo([frame] * 8, kitti.camera[:, :3])
    assert identical.failed and identical.poses is None
    assert identical.reason == "no motion: every frame pair below the static-flow threshold"
    assert identical.stats["static_pairs"] == 7
    black = run_mono_vo([np.zeros((120, 160), np.uint8)] * 8, np.array([[100.0, 0, 80], [0, 100, 60], [0, 0, 1]]))
    assert black.failed and black.poses is None
    assert "too few tracked features (0 < 30)" in black.reason


def test_bad_arguments():
    K = np.eye(3)
    with pytest.raises(InputError, match="needs gt_poses"):
        run_mono_vo([np.zeros((8, 8), np.uint8)] * 2, K, scale="gt")
    with pytest.raises(InputError, match="unknown scale mode"):
        run_mono_vo([], K, scale="metric")
    with pytest.raises(InputError, match="grey uint8"):
        run_mono_vo([np.zeros((8, 8), np.float32)] * 2, K)
    assert run_mono_vo([np.zeros((8, 8), np.uint8)], K).reason == "fewer than two frames"


def road_scene(rng: np.random.Generator, height: float = 1.65, pitch_deg: float = 2.0, n: int = 300):
    """Road points (n, 3) at `height` below a pitched camera, plus 30 % wall outliers, camera frame."""
    xz = np.column_stack([rng.uniform(-6, 6, n), rng.uniform(4, 25, n)])
    road = np.column_stack([xz[:, 0], np.full(n, height), xz[:, 1]])
    walls = np.column_stack([np.full(n * 3 // 10, -5.0), rng.uniform(-1.0, 1.2, n * 3 // 10), rng.uniform(4, 25, n * 3 // 10)])
    c, s = np.cos(np.radians(pitch_deg)), np.sin(np.radians(pitch_deg))
    pitch = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.vstack([road, walls]) @ pitch.T, pitch


def test_road_height_recovers_a_pitched_road_among_walls():
    rng = np.random.default_rng(3)
    points, pitch = road_scene(rng)
    np.testing.assert_allclose(road_normal(2.0), pitch @ [0, 1, 0], atol=1e-12)
    points[:300] += rng.normal(0, 0.02, (300, 3))
    dist, inliers = fit_road_height(points, 2.0, GroundOptions())
    assert dist == pytest.approx(1.65, abs=0.01)
    assert 280 <= inliers <= 300  # the road's 300, none of the 90 wall points
    assert fit_road_height(points[300:], 2.0, GroundOptions()) is None  # walls alone are no road
    assert fit_road_height(points[:7], 2.0, GroundOptions()) is None  # fewer than min_points (8)
    # a pitch 1 deg off: along that normal the road's heights fall from 1.58 to 1.21 m over 4-25 m ahead,
    # the fit lands among them, far from 1.65 (why the drive's pitch is measured)
    off, _ = fit_road_height(points, 1.0, GroundOptions())
    assert 1.21 < off < 1.58


def test_fit_plane_measures_the_pitch():
    rng = np.random.default_rng(3)
    points, pitch = road_scene(rng)
    points[:300] += rng.normal(0, 0.02, (300, 3))
    normal, dist, inliers = fit_plane(points, GroundOptions(), rng)
    assert dist == pytest.approx(1.65, abs=0.01)
    np.testing.assert_allclose(normal, pitch @ [0, 1, 0], atol=0.01)
    assert normal_pitch_deg(normal) == pytest.approx(2.0, abs=0.3)
    assert 280 <= inliers <= 320
    assert fit_plane(points[300:], GroundOptions(), rng) is None  # walls alone are no road
    assert fit_plane(points[:24], GroundOptions(), rng) is None  # fewer than pitch_min_points (25)


def test_road_pitch_is_the_prior_until_warmed_up_then_the_median():
    pitch = RoadPitch(prior_deg=1.0, warmup=3)
    pitch.measured += [0.2, 0.4]
    assert pitch.deg == 1.0
    pitch.measured.append(3.0)
    assert pitch.deg == 0.4


def test_ground_scale_from_projected_pixels():
    rng = np.random.default_rng(4)
    points, _ = road_scene(rng)
    K = np.array([[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1]])
    angle = np.radians(1.0)  # small yaw, then 0.9 m forward: x1 = R x0 + t
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    t = -R @ np.array([0.05, 0.0, 0.9])
    def project(x):
        uv = x @ K.T
        return uv[:, :2] / uv[:, 2:]
    p0, p1 = project(points), project(points @ R.T + t)
    inside = (p0[:, 0] > 0) & (p0[:, 0] < 1241) & (p0[:, 1] < 376) & (p1[:, 0] > 0) & (p1[:, 0] < 1241) & (p1[:, 1] < 376)
    pitch = RoadPitch(prior_deg=0.0, warmup=1)  # the scene's own plane measures its 2 deg at once
    scale, count = ground_scale(p0[inside], p1[inside], K, R, t / np.linalg.norm(t), 376, 1.65, GroundOptions(),
                                pitch, rng)
    assert pitch.measured == [pytest.approx(2.0, abs=1e-6)]
    assert scale == pytest.approx(np.linalg.norm(t), rel=1e-6)
    assert count > 50


def test_status_file_round_trip_and_failed_runs(tmp_path):
    """status.json: numpy counts written as plain JSON, read back as records; the failed runs of a variant;
    a file of another shape is a one-line InputError naming it."""
    from pipeline.references.status import RunStatus, failed_runs, read_status, write_status

    status = {"08_d1": RunStatus(False, "", {"pairs": np.int64(90), "failed_pairs": 3, "scales": np.ones(2)}),
              "09_d2": RunStatus(True, "too few inliers (7 < 8)", {"pairs": 45})}
    write_status(tmp_path / "status.json", status)
    back = read_status(tmp_path / "status.json")
    assert back["08_d1"] == RunStatus(False, "", {"pairs": 90, "failed_pairs": 3, "scales": [1.0, 1.0]})
    assert back["08_d1"].held_pairs() == "3 of 90 pairs held at the previous motion"
    assert failed_runs(back, "d2") == {"09_d2": back["09_d2"]} and failed_runs(back, "d1") == {}
    (tmp_path / "other.json").write_text('{"08_d1": {"ok": true}}')
    with pytest.raises(InputError, match=r"other.json: not a baseline status file \(KeyError"):
        read_status(tmp_path / "other.json")
    with pytest.raises(InputError, match="missing.json: baseline status not found"):
        read_status(tmp_path / "missing.json")
