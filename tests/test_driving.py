"""Driving figures of a drive (`pipeline.evaluation.driving`): exact values on constructed drives, KITTI's
on its real ground truth, and the world benchmark's targets, which KITTI itself must meet; the yaw response
of an estimate, exact on a constructed one and near slope 1, bias 0 for real VO on KITTI."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trajectories import turning as turning_drive

from pipeline.errors import InputError
from pipeline.evaluation.driving import FIGURES, YawResponse, driving_figures, frame_motions, yaw_response


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def pose(rot: np.ndarray, position) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rot, position
    return out


def pitched_straight(frames: int, step: float, pitch_deg: float, stops: int = 0) -> np.ndarray:
    """Forward along world z at `step` m a frame, the camera pitched down, then `stops` frames standing."""
    rot = rot_x(-math.radians(pitch_deg))  # camera z tilted toward world +y (down)
    positions = [k * step for k in range(frames)] + [(frames - 1) * step] * stops
    return np.stack([pose(rot, (0.0, 0.0, z)) for z in positions])


def circle(frames: int, radius: float, yaw_deg: float, ahead: float) -> np.ndarray:
    """A turn at constant yaw per frame (positive: right) about a point `radius` m to the side of the
    vehicle, with the camera `ahead` m in front of that point's axle."""
    poses = []
    for k in range(frames):
        h = math.radians(yaw_deg) * k
        axle = np.array([radius * (1 - math.cos(h)), 0.0, radius * math.sin(h)]) * np.sign(yaw_deg)
        axle[2] = abs(axle[2])
        forward = np.array([math.sin(h), 0.0, math.cos(h)])
        poses.append(pose(rot_y(h), axle + ahead * forward))
    return np.stack(poses)


def test_a_pitched_straight_drive_with_stops():
    drive = pitched_straight(51, 1.0, 1.0, stops=10)  # 50 moving pairs at 36 km/h, 10 stopped
    f = driving_figures([drive], fps=10.0)
    assert f["pairs"] == 60 and f["distance_km"] == pytest.approx(0.05, abs=1e-12)
    assert f["stopped_pct"] == pytest.approx(100 * 10 / 60)
    assert f["vertical_per_forward"] == pytest.approx(-math.tan(math.radians(1.0)), rel=1e-12)
    assert [f[k] for k in ("speed_p5_kmh", "speed_p50_kmh", "speed_p95_kmh")] == pytest.approx([36.0] * 3, rel=1e-12)
    assert f["yaw_p95_deg"] == pytest.approx(0.0, abs=1e-12) and f["right_over_1deg_pct"] == 0.0
    assert f["pitch_p95_deg"] == pytest.approx(0.0, abs=1e-12) and math.isnan(f["lateral_per_yaw_m"])


def test_turns_left_and_right_and_the_camera_ahead_of_the_turning_point():
    radius, ahead, yaw = 10.0, 1.5, 3.0
    right, left = circle(21, radius, yaw, ahead), circle(21, radius, -yaw, ahead)
    f = driving_figures([right, left])
    w = math.radians(yaw)
    assert f["yaw_p95_deg"] == pytest.approx(yaw, rel=1e-9) and f["yaw_over_2deg_pct"] == 100.0
    assert f["right_over_1deg_pct"] == f["left_over_1deg_pct"] == 50.0
    # in camera k the camera moves r (1 - cos w) + L sin w to the side (the exact turn of the module docstring)
    assert f["lateral_per_yaw_m"] == pytest.approx((radius * (1 - math.cos(w)) + ahead * math.sin(w)) / w, rel=1e-9)
    assert f["roll_p95_deg"] == pytest.approx(0.0, abs=1e-9)


def test_motions_and_bad_drives():
    drive = pitched_straight(3, 2.0, 0.0)
    np.testing.assert_allclose(frame_motions(drive)[:, :3, 3], [[0, 0, 2], [0, 0, 2]], atol=1e-12)
    with pytest.raises(InputError, match="at least 2 poses"):
        driving_figures([drive[:1]])
    assert set(driving_figures([drive])) == set(FIGURES)


def test_kitti_ground_truth_and_the_world_targets(reference):
    """Real KITTI 00 + 09 + 10: the figures the world issue measured, and every target of the world
    benchmark inside KITTI's own range (a target KITTI misses would ask the world for the impossible)."""
    from pipeline.datasets.kitti import read_poses
    from pipeline.evaluation.driving import TARGETS, meets

    drives = [read_poses(reference / "kitti_trajectories" / f"{name}_gt.txt") for name in ("00", "09", "10")]
    f = driving_figures(drives)
    assert f["pairs"] == 4540 + 1590 + 1200 and f["distance_km"] == pytest.approx(6.35, abs=0.01)
    assert f["yaw_p95_deg"] == pytest.approx(2.99, abs=0.01) and f["yaw_over_2deg_pct"] == pytest.approx(10.0, abs=0.05)
    assert f["left_over_1deg_pct"] == pytest.approx(8.06, abs=0.01) and f["right_over_1deg_pct"] == pytest.approx(11.46, abs=0.01)
    assert f["stopped_pct"] == pytest.approx(0.56, abs=0.01) and f["vertical_per_forward"] == pytest.approx(-0.018, abs=0.001)
    assert f["speed_p50_kmh"] == pytest.approx(32.1, abs=0.1)
    assert all(meets(name, f[name]) for name in TARGETS), {n: f[n] for n in TARGETS if not meets(n, f[n])}


def test_yaw_response_of_an_estimate_that_under_turns_with_a_bias():
    true = [0.0, 0.1, -0.1, 2.0, 3.0, -2.0, -1.5, 0.5, 0.0, 4.0]
    turning = [abs(g) > 1.0 for g in true]
    # in the turns 0.6 g + 0.4; elsewhere a steady 0.15 deg to the right (where |g| < 0.25) or the truth (0.5)
    estimated = [0.6 * g + 0.4 if turn else (0.15 if abs(g) < 0.25 else g) for g, turn in zip(true, turning)]
    half = 5  # two sequences, pooled: the same fit as one
    pairs = [(turning_drive(true[:half]), turning_drive(estimated[:half])),
             (turning_drive(true[half:]), turning_drive(estimated[half:]))]
    r = yaw_response(pairs)
    assert (r.turning, r.straight) == (5, 4)
    assert r.slope == pytest.approx(0.6, abs=1e-12) and r.bias_deg == pytest.approx(0.4, abs=1e-12)
    assert r.straight_yaw_deg == pytest.approx(0.15, abs=1e-12)
    perfect = yaw_response([(turning_drive(true), turning_drive(true))])
    assert perfect.slope == pytest.approx(1.0, abs=1e-12) and perfect.bias_deg == pytest.approx(0.0, abs=1e-12)
    # no turning frame: no fit, the straight frames' mean only
    assert yaw_response([(turning_drive([0.0, 0.0]), turning_drive([0.3, 0.1]))]) == YawResponse(
        0, None, None, 2, pytest.approx(0.2, abs=1e-12))
    with pytest.raises(InputError, match=r"ground truth of shape \(3, 4, 4\) and estimate of shape \(4, 4, 4\)"):
        yaw_response([(turning_drive([0.0, 1.0]), turning_drive([0.0, 1.0, 2.0]))])


def test_yaw_response_of_real_vo_on_kitti(reference):
    """ORB-SLAM2 on KITTI 00 and the VO examples on 09 and 10 follow the turns: slope within 0.4 % of 1."""
    from pipeline.datasets.kitti import read_poses

    folder = reference / "kitti_trajectories"
    for name, estimate, turning in (("00", "orbslam2", 879), ("09", "vo_example", 387), ("10", "vo_example", 165)):
        r = yaw_response([(read_poses(folder / f"{name}_gt.txt"), read_poses(folder / f"{name}_{estimate}.txt"))])
        assert r.turning == turning and r.slope == pytest.approx(1.0, abs=0.004), name
        assert abs(r.bias_deg) < 0.003 and abs(r.straight_yaw_deg) < 0.025, name


def test_straight_yaw_error_by_speed_and_sequence():
    """benchmarks.straight_yaw: a lean that grows with speed and one at the stops, read off exactly; the
    turning frame (3 deg) is no straight frame; a d2 variant's yaws and steps are per recording frame."""
    from benchmarks.straight_yaw import straight_errors

    pairs = {"stopped": (turning_drive([0.0] * 4, step=0.0), turning_drive([-0.2] * 4, step=0.0)),
             "slow": (turning_drive([0.0] * 10 + [3.0], step=0.3), turning_drive([0.1] * 10 + [2.0], step=0.3)),
             "fast": (turning_drive([0.1] * 6, step=1.0), turning_drive([0.4] * 6, step=1.0))}
    errors = straight_errors(pairs, step=1)
    expected = {"speed 0-0.05 m": (4, -0.2), "speed 0.05-0.4 m": (10, 0.1), "speed 0.4-0.8 m": (0, None),
                "speed 0.8-1.2 m": (6, 0.3), "speed 1.2-inf m": (0, None),
                "sequence stopped": (4, -0.2), "sequence slow": (10, 0.1), "sequence fast": (6, 0.3)}
    assert list(errors) == list(expected)
    for key, (frames, error) in expected.items():
        assert errors[key]["frames"] == frames, key
        assert errors[key]["yaw_error_deg"] == (None if error is None else pytest.approx(error, abs=1e-9)), key
    # the same drives as a d2 variant: per recording frame, 1.0 m a pair is 0.5 m a frame
    halved = straight_errors({"fast": pairs["fast"]}, step=2)
    assert halved["speed 0.4-0.8 m"] == {"frames": 6, "yaw_error_deg": pytest.approx(0.15, abs=1e-9)}
