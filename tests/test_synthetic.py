"""The synthetic world: KITTI layout, exact GT depth and flow, car-like motion, determinism, appearance."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.datasets.kitti import open_sequence, read_calib
from pipeline.datasets.synthetic import (
    CAMERA_HEIGHT,
    DEFAULT_SEQUENCES,
    build_scene,
    camera_matrix,
    gt_flow,
    gt_flow_at_size,
    load_depth,
    render_dataset,
    render_frame,
    resize_flow,
    sequence_gt_flow,
    sequence_trajectory,
)
from pipeline.datasets.synthetic.dataset import calibration, sequence_rng
from pipeline.datasets.synthetic.motion import CAMERA_AHEAD
from pipeline.geometry import invert

W, H, N = 160, 48, 12
SEQUENCES = ("00", "05", "08")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synthetic") / "raw"
    render_dataset(root, SEQUENCES, frames=N, width=W, height=H, seed=0, progress=False)
    return root


def _rgb(path: Path) -> np.ndarray:
    return cv2.imread(str(path))[..., ::-1].astype(np.float32)


def _warp_errors(first: np.ndarray, second: np.ndarray, flow: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Abs grey-level differences between `first` and `second` warped back by the flow, on valid pixels."""
    h, w = valid.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    warped = cv2.remap(second.astype(np.float32), u + flow[0], v + flow[1], cv2.INTER_LINEAR)
    return np.abs(warped - first.astype(np.float32))[valid]


def test_kitti_layout_and_reader(tiny):
    seq = open_sequence(tiny, "08")
    assert len(seq) == N and seq.poses.shape == (N, 4, 4)
    assert [p.name for p in seq.image_paths[:2]] == ["000000.png", "000001.png"]
    np.testing.assert_allclose(seq.times, np.arange(N) / 10.0)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    K = camera_matrix(W, H)
    np.testing.assert_allclose(seq.camera, np.hstack([K, np.zeros((3, 1))]), atol=1e-9)
    assert K[0, 0] == pytest.approx(0.58 * W) and K[0, 2] == pytest.approx((W - 1) / 2)
    calib = read_calib(tiny / "sequences" / "08" / "calib.txt")
    assert sorted(calib) == ["P0", "P1", "P2", "P3"]
    # the rendered camera is KITTI's grey reference camera image_0; KITTI's stereo offsets around it
    baselines = {k: -calib[k][0, 3] / K[0, 0] for k in calib}
    assert baselines == pytest.approx({"P0": 0.0, "P1": 0.54, "P2": -0.06, "P3": 0.48})
    colour = calibration(W, H, "image_2")
    assert {k: -colour[k][0, 3] / K[0, 0] for k in colour} == pytest.approx({"P0": 0.06, "P1": 0.60, "P2": 0.0,
                                                                            "P3": 0.54})
    assert seq.image_paths[0].parent.name == "image_0"
    image = cv2.imread(str(seq.image_paths[0]), cv2.IMREAD_UNCHANGED)
    assert image.shape == (H, W) and image.dtype == np.uint8
    depth = load_depth(tiny, "08")
    assert depth.shape == (N, H, W) and depth.dtype == np.float32
    assert np.isinf(depth).any() and np.nanmin(depth) > 0.5  # sky, and nothing touches the camera


def test_warping_by_gt_flow_reproduces_frames(tiny):
    seq = open_sequence(tiny, "05")
    depth = load_depth(tiny, "05")
    K = seq.camera[:, :3]
    images = [_rgb(p) for p in seq.image_paths]
    for step in (1, 3):
        errors, still, moved = [], [], []
        for i in range(0, N - step, 2):
            j = i + step
            flow, valid = gt_flow(depth[i], seq.poses[i], seq.poses[j], K, depth[j])
            assert valid.mean() > 0.4  # sky, occlusions and, in turns of up to 4 deg a frame, pixels leaving the view
            errors.append(float(_warp_errors(images[i], images[j], flow, valid).mean()))
            still.append(float(_warp_errors(images[i], images[j], np.zeros_like(flow), valid).mean()))
            moved.append(np.abs(flow[:, valid]).mean())
        # The two frames' sensor noise alone (sigma about 2.5 grey levels) differs by 2 sigma / sqrt(pi) * sqrt(2)
        # = 4 on average (measured: 4.7 at step 1, 5.8 at step 3; 15.9 and 20.1 without the flow).
        assert np.mean(errors) < 6.5 and np.mean(still) > 2.5 * np.mean(errors), (step, errors, still)
    assert np.mean(moved) > 0.5
    flow, valid = sequence_gt_flow(tiny, "05", 2, 5)
    reference, ref_valid = gt_flow(depth[2], seq.poses[2], seq.poses[5], K, depth[5])
    np.testing.assert_array_equal(flow, reference)
    np.testing.assert_array_equal(valid, ref_valid)


def test_gt_flow_native_and_at_300x94():
    """One pair at the default native size: warp error at 620x188 and after area-resizing to 300x94."""
    trajectory = sequence_trajectory("03", frames=40)
    scene = build_scene(trajectory, sequence_rng(0, "03_test"))
    K = camera_matrix(620, 188)
    i, j = 30, 32
    (img_i, d_i), (img_j, d_j) = (render_frame(scene, trajectory.poses[k], K, 620, 188) for k in (i, j))
    flow, valid = gt_flow(d_i, trajectory.poses[i], trajectory.poses[j], K, d_j)
    assert np.abs(flow[:, valid]).max() > 5.0  # the car moves at ~50 km/h: real motion
    # Bilinear warping of sharp texture (window frames, paving joints) leaves a tail: mean and median.
    errors = _warp_errors(img_i, img_j, flow, valid)
    assert errors.mean() < 4.0 and np.median(errors) < 2.0, (errors.mean(), np.median(errors))
    small = [cv2.resize(im, (300, 94), interpolation=cv2.INTER_AREA) for im in (img_i, img_j)]
    flow_s, valid_s = gt_flow_at_size(d_i, trajectory.poses[i], trajectory.poses[j], K, 300, 94, d_j)
    assert flow_s.shape == (2, 94, 300) and valid_s.mean() > 0.5
    errors = _warp_errors(small[0], small[1], flow_s, valid_s)
    assert errors.mean() < 4.0 and np.median(errors) < 2.0, (errors.mean(), np.median(errors))
    # Without the flow, the frames differ far more: the check has teeth.
    assert _warp_errors(img_i, img_j, np.zeros_like(flow), valid).mean() > 3 * errors.mean()


def test_projected_poles_land_where_rendered():
    """Points on poles, projected through the poses, hit pixels whose depth is that pole's."""
    trajectory = sequence_trajectory("01", frames=30)
    scene = build_scene(trajectory, sequence_rng(0, "01"))
    K = camera_matrix(W, H)
    hits = 0
    for k in (0, 15, 29):
        _, depth = render_frame(scene, trajectory.poses[k], K, W, H)
        world_to_cam = invert(trajectory.poses[k])
        for x, z, radius, _y_top, _y_bottom, *_ in scene.cylinders:
            point = world_to_cam @ np.array([x, CAMERA_HEIGHT - 1.0, z, 1.0])  # axis, 1 m above the road
            if point[2] < 2.0:
                continue
            u, v = K[0, 0] * point[0] / point[2] + K[0, 2], K[1, 1] * point[1] / point[2] + K[1, 2]
            if not (0 <= round(u) < W and 0 <= round(v) < H):
                continue
            if abs(round(u) - u) * point[2] / K[0, 0] > 0.8 * radius:
                continue  # the pixel centre's ray passes beside a pole thinner than a pixel
            seen = depth[round(v), round(u)]
            assert seen <= point[2] + 0.05, "a pole was not drawn where it projects"
            if abs(seen - (point[2] - radius)) < radius + 0.02:
                hits += 1
    assert hits >= 3


def test_ground_depth_matches_camera_height(tiny):
    """Depth of the road just ahead lands on the road plane y = 1.65 of the road's frame, which the pose
    file (first camera = identity, KITTI's convention) reaches through the first camera's road pose."""
    seq = open_sequence(tiny, "00")
    depth = load_depth(tiny, "00")
    K = seq.camera[:, :3]
    first = sequence_trajectory("00", frames=N).poses[0]
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    u, v = W // 2, H - 1  # bottom centre: the road just ahead
    for k in range(N):
        z = depth[k, v, u]
        point = first @ seq.poses[k] @ np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z, 1.0])
        assert point[1] == pytest.approx(CAMERA_HEIGHT, abs=0.01)  # on the road plane y = 1.65


def test_the_world_drives_like_kitti():
    """Every split of the configured world (training, validation, test drives, as `lsvo data` renders them)
    meets every KITTI range of `driving.TARGETS`: turns both ways as sharp and as often as KITTI's,
    few stops, the camera pitched down and ahead of the axle, road shake."""
    from benchmarks.world_motion import world_columns
    from pipeline.evaluation.driving import TARGETS, meets

    columns = world_columns(Path(__file__).resolve().parents[1] / "params.yaml", None)
    assert len(columns) == 3
    for split, figures in columns.items():
        assert all(meets(f, figures[f]) for f in TARGETS), (split, {f: figures[f] for f in TARGETS if not meets(f, figures[f])})
        assert 10.0 < figures["speed_p5_kmh"] < 18.0 and 28.0 < figures["speed_p50_kmh"] < 42.0 < figures["speed_p95_kmh"]


def test_a_mirrored_drive_is_the_drive_reflected():
    """mirrored=True turns every bend and turn the other way and changes nothing else: the path is the
    unmirrored one's reflected in x, the same speeds, the opposite yaw rates and net turn."""
    from pipeline.datasets.synthetic import net_turn_deg

    drive, mirrored = sequence_trajectory("04", frames=200), sequence_trajectory("04", frames=200, mirrored=True)
    assert np.array_equal(mirrored.speed, drive.speed) and np.array_equal(mirrored.yaw_rate, -drive.yaw_rate)
    assert np.array_equal(mirrored.path_xz, drive.path_xz * [-1.0, 1.0])
    assert np.array_equal(mirrored.poses[:, [0, 2], 3], drive.poses[:, [0, 2], 3] * [-1.0, 1.0])
    assert net_turn_deg(mirrored) == -net_turn_deg(drive)
    assert net_turn_deg(drive) == pytest.approx(255.7, abs=0.05)  # 04 of the quick training set turns right


def test_render_dataset_renders_the_mirrored_drives_mirrored(tmp_path):
    """render_dataset(mirrored=...) writes the mirrored drive's poses for those sequences only."""
    render_dataset(tmp_path, ["00", "03"], frames=4, width=64, height=24, seed=0, progress=False, mirrored={"03"})
    for name, mirrored in (("00", False), ("03", True)):
        poses = sequence_trajectory(name, frames=4, mirrored=mirrored).poses
        np.testing.assert_allclose(open_sequence(tmp_path, name).poses, invert(poses[0]) @ poses, atol=1e-9)
    unmirrored = sequence_trajectory("03", frames=4).poses
    assert np.abs(open_sequence(tmp_path, "03").poses - invert(unmirrored[0]) @ unmirrored).max() > 1e-3


def test_turn_balanced_cancels_the_net_turn():
    """The greedy partition on constructed turns (largest first, each mirrored when that moves the sum
    toward zero), and on the configured training drives: their net turn +259 deg -> -23 deg."""
    from pipeline.config import Params
    from pipeline.datasets.synthetic import net_turn_deg, turn_balanced

    # 256 -> 256; -95 -> 161; -86 -> 75; 81.5 mirrored -> -6.5; 70 -> 63.5; 59.5 mirrored -> 4; -26.5 -> -22.5
    turns = {"00": -26.5, "01": 70.0, "02": 59.5, "03": -86.0, "04": 256.0, "05": 81.5, "06": -95.0}
    assert turn_balanced(turns) == {"02", "05"}
    assert turn_balanced({"a": 10.0, "b": 10.0}) == {"b"} and turn_balanced({"a": 5.0}) == frozenset()
    params = Params.load(Path(__file__).resolve().parents[1] / "params.yaml")
    spec, synth = params.spec("synthetic"), params.synth
    mirrored = synth.mirrored(spec.train)
    drives = {n: net_turn_deg(sequence_trajectory(n, synth.frames_of(n), synth.seed, n in mirrored)) for n in spec.train}
    unbalanced = sum(net_turn_deg(sequence_trajectory(n, synth.frames_of(n), synth.seed)) for n in spec.train)
    assert mirrored == {"02", "05"} and unbalanced == pytest.approx(259.0, abs=0.5)
    assert sum(drives.values()) == pytest.approx(-23.0, abs=0.5) and abs(sum(drives.values())) < min(map(abs, drives.values()))


def test_default_set_is_car_like():
    for name in DEFAULT_SEQUENCES:
        trajectory = sequence_trajectory(name)
        poses = trajectory.poses
        speeds = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * 10 * 3.6
        assert speeds.max() <= 62.0  # 60 km/h at the axle; the camera ahead of it swings a little faster in turns
        assert np.rad2deg(np.abs(trajectory.yaw_rate)).max() <= 40.0 + 1e-9
        assert np.abs(poses[:, 1, 3]).max() < 0.02  # camera stays 1.65 m above the road
        pitch = np.rad2deg(np.arcsin(poses[:, 1, 2]))  # forward axis vs. the road plane, + = looking down
        roll = np.rad2deg(np.arcsin(np.abs(poses[:, 1, 0])))  # right axis vs. the road plane
        assert np.abs(pitch).max() < 4.0 and roll.max() < 3.0 and np.median(pitch) > 0.3
        # the camera rides CAMERA_AHEAD in front of the rear axle, whose path the road follows
        np.testing.assert_allclose(poses[0, [0, 2], 3], [0.0, CAMERA_AHEAD], atol=1e-12)


@pytest.mark.slow  # two spawned renderer processes beside the caller: every core
def test_deterministic_bytes(tiny, tmp_path):
    """The same files whatever the worker count (two spawned renderers here, one in `tiny`)."""
    render_dataset(tmp_path / "again", ["08", "00"], frames=N, width=W, height=H, seed=0, progress=False, workers=2)
    files = sorted(p.relative_to(tmp_path / "again") for p in (tmp_path / "again").rglob("*") if p.is_file())
    assert len(files) == 2 * (N + 4)
    for rel in files:
        assert (tmp_path / "again" / rel).read_bytes() == (tiny / rel).read_bytes(), rel
    render_dataset(tmp_path / "other", ["08"], frames=N, width=W, height=H, seed=1, progress=False)
    assert (tmp_path / "other" / "poses" / "08.txt").read_bytes() != (tiny / "poses" / "08.txt").read_bytes()


def test_sequences_differ_in_appearance(tiny):
    stats = []
    for name in SEQUENCES:
        images = np.stack([_rgb(p) for p in open_sequence(tiny, name).image_paths])
        stats.append(np.concatenate([images.mean((0, 1, 2)), images.std((0, 1, 2))]))
    for a in range(len(stats)):
        for b in range(a + 1, len(stats)):
            assert np.abs(stats[a] - stats[b]).max() > 5.0, (SEQUENCES[a], SEQUENCES[b])


def test_gt_flow_analytic_cases():
    K = camera_matrix(40, 20)
    depth = np.full((20, 40), 10.0)
    flow, valid = gt_flow(depth, np.eye(4), np.eye(4), K)
    assert valid.all() and np.abs(flow).max() < 1e-4
    # Sideways move of the camera by 0.5 m in front of a wall at 10 m: flow = -f * 0.5 / 10 everywhere.
    pose_j = np.eye(4)
    pose_j[0, 3] = 0.5
    flow, valid = gt_flow(depth, np.eye(4), pose_j, K)
    expected = -K[0, 0] * 0.5 / 10.0
    np.testing.assert_allclose(flow[0, valid], expected, rtol=1e-6)
    np.testing.assert_allclose(flow[1, valid], 0.0, atol=1e-6)
    assert not valid[:, :2].any() and valid[:, 2:].all()  # the left columns leave the view
    sky = depth.copy()
    sky[:5] = np.inf
    _, valid = gt_flow(sky, np.eye(4), pose_j, K)
    assert not valid[:5].any()
    # An object at 2 m in frame j hides the wall behind it: occluded, hence invalid.
    depth_j = depth.copy()
    depth_j[8:12, 10:20] = 2.0
    _, valid = gt_flow(depth, np.eye(4), pose_j, K, depth_j)
    assert not valid[9:11, 14:20].any() and valid[0:5, 2:10].all() and valid[14:, 2:].all()


def test_resize_flow_scales_and_masks():
    flow = np.stack([np.full((20, 40), 4.0), np.full((20, 40), -2.0)]).astype(np.float32)
    valid = np.ones((20, 40), bool)
    valid[0, 0] = False
    out, ok = resize_flow(flow, valid, 20, 10)
    assert out.shape == (2, 10, 20) and not ok[0, 0] and ok.sum() == 199
    np.testing.assert_allclose(out[0, ok], 2.0)
    np.testing.assert_allclose(out[1, ok], -1.0)


def test_driving_pairs_are_exact_and_do_not_depend_on_threads(tiny):
    from pipeline.datasets.synthetic.pairs import driving_pairs
    from pipeline.imaging import resize

    pairs = driving_pairs(tiny, ["00", "05"], 80, 24, 6, steps=(2,), seed=3, workers=2)
    serial = driving_pairs(tiny, ["00", "05"], 80, 24, 6, steps=(2,), seed=3, workers=1)
    for (a, b, flow), (a1, _b1, flow1) in zip(pairs, serial):
        np.testing.assert_array_equal(a, a1)
        np.testing.assert_array_equal(flow, flow1)
        assert a.shape == b.shape == (24, 80, 3) and flow.shape == (2, 24, 80) and flow.dtype == np.float32
        assert np.isnan(flow).any() and np.isfinite(flow).mean() > 0.4  # NaN where the GT is unknown
    # Each pair is frames (i, i + 2) of a sequence at 80x24 with the GT flow at that size.
    seq = open_sequence(tiny, "05")
    depth = load_depth(tiny, "05")
    found = 0
    for i in range(N - 2):
        first = resize(cv2.imread(str(seq.image_paths[i]))[..., ::-1], 80, 24)
        for a, _b, flow in pairs:
            if np.array_equal(a, first):
                truth, valid = gt_flow_at_size(depth[i], seq.poses[i], seq.poses[i + 2], seq.camera[:, :3], 80, 24,
                                               depth[i + 2])
                np.testing.assert_array_equal(np.isfinite(flow[0]), valid)
                np.testing.assert_allclose(flow[:, valid], truth[:, valid], atol=1e-6)
                found += 1
    assert found >= 1
