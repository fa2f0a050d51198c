"""KITTI odometry layout: read and write poses, times, calibration and sequences.

Layout (also what the synthetic world writes)::

    <root>/sequences/NN/image_0/000000.png ...  grey left   (image_1 grey right)
    <root>/sequences/NN/image_2/000000.png ...  colour left (image_3 colour right)
    <root>/sequences/NN/times.txt                one timestamp (s) a line
    <root>/sequences/NN/calib.txt                "P0: 12 numbers" ... "P3: ..." (3x4, row-major)
    <root>/poses/NN.txt                          one 3x4 camera-to-world pose a line, 12 numbers
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pipeline.datasets.sequence import RawSequence
from pipeline.errors import InputError
from pipeline.io import atomic_path

FPS = 10.0
SEQUENCES_WITH_POSES = tuple(f"{i:02d}" for i in range(11))
ALL_SEQUENCES = tuple(f"{i:02d}" for i in range(22))
TRAIN_SEQUENCES = tuple(f"{i:02d}" for i in range(8))
TEST_SEQUENCES = ("08", "09", "10")
# Camera folder -> (projection row in calib.txt, colour?)
CAMERAS = {"image_0": ("P0", False), "image_1": ("P1", False), "image_2": ("P2", True), "image_3": ("P3", True)}


def read_poses(path: Path) -> np.ndarray:
    """KITTI pose file -> (N, 4, 4) float64 camera-to-world. InputError names file:line on bad rows."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: pose file not found")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise InputError(f"{path}:{number}: not a number in pose line") from None
        if len(values) != 12:
            raise InputError(f"{path}:{number}: expected 12 numbers in a pose line, got {len(values)}")
        if not np.all(np.isfinite(values)):
            raise InputError(f"{path}:{number}: pose line holds NaN or infinity")
        rows.append(values)
    if not rows:
        raise InputError(f"{path}: empty pose file")
    poses = np.zeros((len(rows), 4, 4))
    poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    poses[:, 3, 3] = 1.0
    return poses


def format_poses(poses: np.ndarray) -> str:
    """(N, 3|4, 4) -> KITTI pose file text, 12 numbers a line."""
    flat = np.asarray(poses, dtype=np.float64)[:, :3, :].reshape(len(poses), 12)
    return "".join(" ".join(f"{v:.12e}" for v in row) + "\n" for row in flat)


def write_poses(path: Path, poses: np.ndarray) -> None:
    """Write (N, 3|4, 4) poses as a KITTI pose file, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(format_poses(poses))


def read_times(path: Path) -> np.ndarray:
    """times.txt -> (N,) float64 seconds."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: times file not found")
    try:
        return np.array([float(v) for v in path.read_text().split()], dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: not a number in times file") from None


def write_times(path: Path, times: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{t:e}\n" for t in times))


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """calib.txt -> {"P0": (3, 4), ...}. Lines without 12 numbers (e.g. Tr) are kept if 12 long."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: calibration file not found")
    calib = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if ":" not in line:
            continue
        key, values = line.split(":", 1)
        try:
            numbers = [float(v) for v in values.split()]
        except ValueError:
            raise InputError(f"{path}:{number}: not a number in calibration row {key}") from None
        if len(numbers) == 12:
            calib[key.strip()] = np.asarray(numbers).reshape(3, 4)
    return calib


def write_calib(path: Path, calib: dict[str, np.ndarray]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{k}: " + " ".join(f"{v:.12e}" for v in np.ravel(m)) + "\n" for k, m in calib.items()))


def image_paths(folder: Path) -> list[Path]:
    """Frames NNNNNN.png of a camera folder in order; InputError on gaps, extras or an empty folder."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: image folder not found")
    files = sorted(p for p in folder.iterdir() if p.is_file())
    frames = [p for p in files if re.fullmatch(r"\d{6}\.png", p.name)]
    extra = sorted({p.name for p in files} - {p.name for p in frames})
    if extra:
        raise InputError(f"{folder}: unexpected files {extra[:3]}{' ...' if len(extra) > 3 else ''}")
    if not frames:
        raise InputError(f"{folder}: no frames NNNNNN.png")
    numbers = [int(p.stem) for p in frames]
    if numbers != list(range(len(numbers))):
        missing = sorted(set(range(numbers[-1] + 1)) - set(numbers))
        raise InputError(f"{folder}: missing frames {[f'{m:06d}.png' for m in missing[:3]]}")
    return frames


def available_sequences(root: Path) -> list[str]:
    folder = Path(root) / "sequences"
    return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []


def open_sequence(root: Path, name: str, camera: str = "auto", dataset: str = "kitti") -> RawSequence:
    """Validated KITTI sequence `name` under `root`.

    camera: "image_0".."image_3", or "auto" (colour left if present, else grey left). Poses are
    read from <root>/poses/NN.txt when present; their count must equal the image count.
    """
    root = Path(root)
    folder = root / "sequences" / name
    if not folder.is_dir():
        known = available_sequences(root)
        raise InputError(f"{folder}: unknown sequence {name!r} (found: {', '.join(known) or 'none'})")
    if camera == "auto":
        camera = next((c for c in ("image_2", "image_0") if (folder / c).is_dir()), "image_2")
    if camera not in CAMERAS:
        raise InputError(f"unknown camera folder {camera!r} (choose from {', '.join(CAMERAS)})")
    frames = image_paths(folder / camera)
    times = read_times(folder / "times.txt")
    if len(times) != len(frames):
        raise InputError(f"{folder / 'times.txt'}: {len(times)} timestamps for {len(frames)} images")
    row, _ = CAMERAS[camera]
    calib = read_calib(folder / "calib.txt")
    if row not in calib:
        raise InputError(f"{folder / 'calib.txt'}: no {row} row for {camera}")
    poses = None
    pose_file = root / "poses" / f"{name}.txt"
    if pose_file.exists():
        poses = read_poses(pose_file)
        if len(poses) != len(frames):
            raise InputError(f"{pose_file}: {len(poses)} poses for {len(frames)} images in {folder / camera}")
    return RawSequence(
        dataset=dataset, name=name, image_paths=frames, times=times, camera=calib[row], fps=FPS,
        poses=poses, source=str(folder / camera), extra={"camera": camera},
    )
