"""Dataset layout readers: KITTI (tiny fixture, real reference frames, kitti_mini) and Malaga (fixture)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.datasets import kitti, malaga
from pipeline.datasets.download import import_kitti
from pipeline.datasets.sequence import read_image
from pipeline.errors import InputError
from pipeline.geometry import relative_pose

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"
MALAGA_T0 = 1261229981.580023


def image_bytes(suffix: str, value: int, shape: tuple[int, ...] = (6, 8)) -> bytes:
    ok, data = cv2.imencode(suffix, np.full(shape, value, np.uint8))
    assert ok
    return data.tobytes()


def pose_text(count: int, step: float = 1.0) -> str:
    """KITTI pose lines: identity rotation, moving `step` m forward (z) per frame."""
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, 2, 3] = step * np.arange(count)
    return kitti.format_poses(poses)


def kitti_files(sequence: str = "00", frames: int = 3, with_poses: bool = True) -> dict[str, bytes]:
    """Relative path -> bytes of a tiny KITTI odometry sequence (grey left camera)."""
    row = lambda tx: " ".join(f"{v:e}" for v in (700.0, 0, 4.0, tx, 0, 700.0, 3.0, 0, 0, 0, 1.0, 0))
    calib = "".join(f"P{i}: {row(-350.0 if i % 2 else 0.0)}\n" for i in range(4))
    files = {f"sequences/{sequence}/image_0/{i:06d}.png": image_bytes(".png", 10 * i + 5) for i in range(frames)}
    files[f"sequences/{sequence}/times.txt"] = "".join(f"{0.1 * i:e}\n" for i in range(frames)).encode()
    files[f"sequences/{sequence}/calib.txt"] = calib.encode()
    if with_poses:
        files[f"poses/{sequence}.txt"] = pose_text(frames).encode()
    return files


MALAGA_CALIB = """\
# Rectified stereo camera parameters (test fixture in the extracts' format)
# Units: pixels; baseline in metres

[CAMERA_LEFT]
resolution=[1024 768]
# intrinsics
cx=512.5       // principal point x
cy=384.25
fx=800.0
fy=801.0
dist=[0 0 0 0 0]

[CAMERA_RIGHT]
resolution=[1024 768]
cx=512.5
cy=384.25
fx=800.0
fy=801.0
dist=[0 0 0 0 0]

[CAMERA_LEFT2RIGHT_POSE]
pose_quaternion=[0.12 0 0 1 0 0 0]
"""


def malaga_stamps(frames: int) -> list[str]:
    return [f"{MALAGA_T0 + 0.05 * i:.6f}" for i in range(frames)]


def malaga_files(extract: str = "07", frames: int = 4) -> dict[str, bytes]:
    """Relative path -> bytes of a tiny Malaga extract (stereo JPEGs and calibration file)."""
    folder = malaga.extract_folder(extract)
    images = f"{folder}/{folder}_rectified_1024x768_Images"
    files = {f"{folder}/camera_params_rectified_a=0_1024x768.txt": MALAGA_CALIB.encode(),
             f"{folder}/{folder}_all-sensors_GPS.txt": b"% Time Lat Lon ...\n"}
    for i, stamp in enumerate(malaga_stamps(frames)):
        for side in ("left", "right"):
            files[f"{images}/img_CAMERA1_{stamp}_{side}.jpg"] = image_bytes(".jpg", 20 * i + 10, (6, 8, 3))
    return files


def write_files(root: Path, files: dict[str, bytes]) -> Path:
    for name, data in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return root


@pytest.fixture
def kitti_source(tmp_path: Path) -> Path:
    return write_files(tmp_path / "kitti_src", kitti_files("00", 3))


@pytest.fixture
def malaga_source(tmp_path: Path) -> tuple[Path, Path]:
    root = write_files(tmp_path / "malaga_src", malaga_files("07", 4))
    poses = write_files(tmp_path / "orbslam2", {"07.txt": pose_text(4, 0.5).encode()})
    return root, poses


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


# ------------------------------------------------------------------------------------ KITTI

def test_kitti_fixture_import_copy_opens(kitti_source: Path, tmp_path: Path) -> None:
    target = tmp_path / "raw" / "kitti"
    assert import_kitti(kitti_source, target, mode="copy") == ["00"]
    assert not (target / "sequences" / "00").is_symlink()
    seq = kitti.open_sequence(target, "00")
    assert len(seq) == 3 and seq.extra["camera"] == "image_0" and seq.fps == 10.0
    np.testing.assert_array_equal(seq.times, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 1.0, 2.0])
    assert seq.camera[0, 0] == 700.0 and seq.camera[0, 2] == 4.0
    assert read_image(seq.image_paths[2], color=False)[0, 0, 0] == 25
    before = snapshot(kitti_source)
    assert import_kitti(kitti_source, target, sequences=["0"], mode="link") == ["00"]  # replaces the copy
    assert (target / "sequences" / "00").is_symlink() and len(kitti.open_sequence(target, "00")) == 3
    assert snapshot(kitti_source) == before and not list(target.glob(".staging-*"))


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda root: (root / "sequences/00/image_0/000001.png").unlink(), "missing frames ['000001.png']"),
        (lambda root: (root / "sequences/00/image_0/notes.txt").write_text("x"), "unexpected files ['notes.txt']"),
        (lambda root: (root / "poses/00.txt").write_text(pose_text(2)), "2 poses for 3 images"),
        (lambda root: (root / "sequences/00/times.txt").write_text("0\n0.1\n"), "2 timestamps for 3 images"),
        (lambda root: (root / "sequences/00/image_0/000002.png").write_bytes(
            image_bytes(".png", 25)[:-20]), "000002.png: truncated or corrupt image"),
        (lambda root: os.rename(root / "sequences", root / "seqs"), "not a KITTI odometry folder"),
    ],
)
def test_kitti_import_validation_names_the_file(kitti_source: Path, tmp_path: Path, damage, message: str) -> None:
    damage(kitti_source)
    target = tmp_path / "target"
    with pytest.raises(InputError, match=None) as info:
        import_kitti(kitti_source, target, mode="link")
    assert message in str(info.value) and "\n" not in str(info.value)
    assert not target.exists()  # validated before anything is written


def test_kitti_import_unknown_sequence_ids(kitti_source: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="unknown KITTI sequence id '22'"):
        import_kitti(kitti_source, tmp_path / "t", sequences=["22"])
    with pytest.raises(InputError, match=r"unknown sequence '05' \(found: 00\)"):
        import_kitti(kitti_source, tmp_path / "t", sequences=[5])


def test_kitti06_reference_frames_and_ground_truth() -> None:
    folder = REFERENCE / "kitti06_frames"
    if not folder.is_dir():
        pytest.skip("reference KITTI 06 frames absent")
    assert read_image(folder / "kitti06-12.png", color=False).shape == (370, 1226, 1)
    assert read_image(folder / "kitti06-13-color.png", color=True).shape == (370, 1226, 3)
    poses = kitti.read_poses(folder / "06_gt_poses.txt")
    times = kitti.read_times(folder / "06_times.txt")
    assert poses.shape == (1101, 4, 4) and times.shape == (1101,)
    motion = relative_pose(poses[12], poses[13])
    assert motion[2, 3] == pytest.approx(1.193, abs=0.005)  # about 1.19 m forward (z)
    assert np.hypot(motion[0, 3], motion[1, 3]) < 0.03
    assert np.degrees(np.arccos((np.trace(motion[:3, :3]) - 1) / 2)) < 1.0
    assert times[13] - times[12] == pytest.approx(0.1039, abs=1e-4)
    assert relative_pose(poses[435], poses[436])[2, 3] == pytest.approx(0.878, abs=0.005)


def test_kitti_mini_import_link_then_open(tmp_path: Path) -> None:
    source = REFERENCE / "kitti_mini"
    if not source.is_dir():
        pytest.skip("reference kitti_mini absent")
    before = snapshot(source)
    target = tmp_path / "raw" / "kitti"
    assert import_kitti(source, target, mode="link") == ["00"]
    link = target / "sequences" / "00"
    assert link.is_symlink() and link.resolve() == (source / "sequences" / "00").resolve()
    assert (target / "poses" / "00.txt").is_symlink()
    seq = kitti.open_sequence(target, "00")
    assert len(seq) == 300 and seq.extra["camera"] == "image_0"
    assert seq.camera[0, 0] == pytest.approx(718.856) and seq.camera[1, 2] == pytest.approx(185.2157)
    np.testing.assert_allclose(np.diff(seq.times), 0.1, atol=0.01)
    gt = kitti.read_poses(REFERENCE / "kitti_trajectories" / "00_gt.txt")[:300]
    np.testing.assert_array_equal(seq.poses, gt)
    assert read_image(seq.image_paths[299], color=False).shape == (376, 1241, 1)
    assert snapshot(source) == before  # link mode wrote nothing into the read-only source


# ----------------------------------------------------------------------------------- Malaga

def test_malaga_open_reads_names_calibration_and_poses(malaga_source: tuple[Path, Path]) -> None:
    root, poses = malaga_source
    seq = malaga.open_malaga_sequence(root, "07", poses)
    assert (seq.dataset, seq.name, seq.fps, len(seq)) == ("malaga", "07", 20.0, 4)
    np.testing.assert_array_equal(seq.times, [float(s) for s in malaga_stamps(4)])
    assert seq.image_paths[0].name == f"img_CAMERA1_{MALAGA_T0:.6f}_left.jpg"
    np.testing.assert_array_equal(seq.camera, [[800.0, 0, 512.5, 0], [0, 801.0, 384.25, 0], [0, 0, 1, 0]])
    np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 0.5, 1.0, 1.5])
    right = malaga.open_malaga_sequence(root, 7, poses, camera="right")
    assert right.image_paths[3].name.endswith("_right.jpg")
    assert right.camera[0, 3] == pytest.approx(-800.0 * 0.12)
    assert read_image(right.image_paths[0], color=True).shape == (6, 8, 3)


def test_malaga_default_intrinsics_without_calibration_file(malaga_source: tuple[Path, Path]) -> None:
    root, _ = malaga_source
    malaga.calibration_file(root, "07").unlink()
    seq = malaga.open_malaga_sequence(root, "07", None, camera="right")
    assert seq.extra["calibration"] == "default" and seq.poses is None
    assert (seq.camera[0, 0], seq.camera[0, 2], seq.camera[1, 2]) == (795.11588, 517.12973, 395.59665)
    assert seq.camera[0, 3] == pytest.approx(-795.11588 * 0.119471)


def test_malaga_unpaired_images(malaga_source: tuple[Path, Path]) -> None:
    root, _ = malaga_source
    stamp = malaga_stamps(4)[2]
    (malaga.image_folder(root, "07") / f"img_CAMERA1_{stamp}_right.jpg").unlink()
    with pytest.raises(InputError, match=f"1 images missing their stereo partner.*{stamp}_right.jpg"):
        malaga.open_malaga_sequence(root, "07")
    seq = malaga.open_malaga_sequence(root, "07", allow_unpaired=True)
    assert len(seq) == 3 and float(stamp) not in seq.times


@pytest.mark.parametrize(
    ("damage", "call", "message"),
    [
        (lambda root, poses: (poses / "07.txt").write_text(pose_text(6)), {},
         "07.txt: 6 poses for 4 stereo frames"),
        (lambda root, poses: (malaga.image_folder(root, "07") / "Thumbs.db").write_bytes(b"x"), {},
         "unexpected files ['Thumbs.db']"),
        (lambda root, poses: os.rename(malaga.image_folder(root, "07"), root / "images"), {},
         "_rectified_1024x768_Images: image folder not found"),
        (lambda root, poses: None, {"extract": "16"}, "unknown Malaga extract id '16'"),
        (lambda root, poses: None, {"extract": "08"}, "Malaga extract 08 not found (found: 07)"),
        (lambda root, poses: (poses / "07.txt").unlink(), {}, "07.txt: pose file not found"),
        (lambda root, poses: malaga.calibration_file(root, "07").write_text("[CAMERA_LEFT]\ncx=1\n"), {},
         "cannot read left camera parameters"),
    ],
)
def test_malaga_validation_names_the_file(malaga_source: tuple[Path, Path], damage, call: dict, message: str) -> None:
    root, poses = malaga_source
    damage(root, poses)
    with pytest.raises(InputError) as info:
        malaga.open_malaga_sequence(root, call.get("extract", "07"), poses)
    assert message in str(info.value) and "\n" not in str(info.value)
    if "poses" in message:
        assert "another extract" in str(info.value)


def test_malaga_import_link_and_copy(malaga_source: tuple[Path, Path], tmp_path: Path) -> None:
    root, poses = malaga_source
    before = snapshot(root)
    for mode in ("link", "copy"):
        target = tmp_path / f"malaga_{mode}"
        assert malaga.import_malaga(root, target, ["07"], poses, mode=mode) == ["07"]
        folder = target / malaga.extract_folder("07")
        assert folder.is_symlink() == (mode == "link")
        assert (target / "poses" / "07.txt").is_symlink() == (mode == "link")
        seq = malaga.open_malaga_sequence(target, "07")  # poses found in <target>/poses
        assert len(seq) == 4 and seq.extra["calibration"] == "file"
        np.testing.assert_allclose(seq.poses[:, 2, 3], [0.0, 0.5, 1.0, 1.5])
    copied = tmp_path / "malaga_copy" / malaga.extract_folder("07")
    assert sorted(p.name for p in copied.iterdir()) == [
        "camera_params_rectified_a=0_1024x768.txt", "malaga-urban-dataset-extract-07_rectified_1024x768_Images"]
    assert snapshot(root) == before


def test_malaga_import_refuses_truncated_jpeg(malaga_source: tuple[Path, Path], tmp_path: Path) -> None:
    root, poses = malaga_source
    bad = malaga.image_folder(root, "07") / f"img_CAMERA1_{malaga_stamps(4)[1]}_right.jpg"
    bad.write_bytes(bad.read_bytes()[:-30])
    with pytest.raises(InputError, match=f"{bad.name}: truncated or corrupt image"):
        malaga.import_malaga(root, tmp_path / "t", ["07"], poses)
    assert not (tmp_path / "t").exists()
