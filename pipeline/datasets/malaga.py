"""Málaga Urban Dataset (2013) extracts: layout, calibration, reader, import and download.

Layout of one extract as its official zip unpacks (https://www.mrpt.org/MalagaUrbanDataset,
Blanco-Claraco et al., IJRR 2014), kept as is; only ``poses/`` is added::

    <root>/malaga-urban-dataset-extract-07/
        malaga-urban-dataset-extract-07_rectified_1024x768_Images/
            img_CAMERA1_1261229981.580023_left.jpg    rectified stereo pair, Unix time (s) in the name,
            img_CAMERA1_1261229981.580023_right.jpg   20 Hz
        camera_params_rectified_a=0_1024x768.txt      [CAMERA_LEFT] cx= cy= fx= fy=, [CAMERA_RIGHT] ...,
                                                      [CAMERA_LEFT2RIGHT_POSE] pose_quaternion=[x y z qr qx qy qz]
        (also a 800x600 image folder and its camera_params file, GPS/IMU/laser logs: unused)
    <root>/poses/07.txt                               user-supplied KITTI-format trajectory

The extracts have no 6-DoF ground truth (GPS positions only); as in the LS-VO paper, which used
stereo ORB-SLAM2 output, the user supplies one KITTI pose file per extract with one pose per
stereo frame (timestamp with both a left and a right image).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from pipeline.datasets import download
from pipeline.datasets.kitti import read_poses
from pipeline.datasets.sequence import RawSequence
from pipeline.errors import InputError

FPS = 20.0
EXTRACTS = tuple(f"{i:02d}" for i in range(1, 16))
TRAIN_EXTRACTS = ("01", "04", "06", "07", "08", "10", "11")
TEST_EXTRACTS = ("02", "03", "09")
MALAGA_BASE_URL = "https://ingmec.ual.es/~jlblanco/malaga-urban-dataset/extracts/"
# Rectified intrinsics (fx, fy, cx, cy in pixels) and stereo baseline (m) of the extracts'
# camera_params_rectified_a=0_<size>.txt, used when that file is absent.
DEFAULT_CAMERA = {
    "1024x768": (795.11588, 795.11588, 517.12973, 395.59665, 0.119471),
    "800x600": (621.18428, 621.18428, 404.0076, 309.05989, 0.119471),
}
_IMAGE_NAME = re.compile(r"img_CAMERA1_(\d+\.\d+)_(left|right)\.jpg")


def extract_folder(extract: str) -> str:
    return f"malaga-urban-dataset-extract-{extract}"


def image_folder(root: Path, extract: str, resolution: str = "1024x768") -> Path:
    name = extract_folder(extract)
    return Path(root) / name / f"{name}_rectified_{resolution}_Images"


def calibration_file(root: Path, extract: str, resolution: str = "1024x768") -> Path:
    return Path(root) / extract_folder(extract) / f"camera_params_rectified_a=0_{resolution}.txt"


def read_calibration(path: Path) -> dict[str, dict[str, str]]:
    """camera_params_*.txt -> {section: {key: value}}; ``#`` and ``//`` start comments."""
    sections: dict[str, dict[str, str]] = {}
    current = ""
    for line in Path(path).read_text(errors="replace").splitlines():
        line = re.split(r"#|//", line, maxsplit=1)[0].strip()
        if line.startswith("[") and line.endswith("]"):
            current = line[1:-1].strip()
        elif "=" in line:
            key, value = line.split("=", 1)
            sections.setdefault(current, {})[key.strip()] = value.strip()
    return sections


def camera_projection(root: Path, extract: str, camera: str = "left",
                      resolution: str = "1024x768") -> tuple[np.ndarray, str]:
    """(3, 4) rectified projection matrix of `camera`, KITTI style: [K | 0] left, [K | (-fx b, 0, 0)] right.

    Read from the extract's calibration file, else `DEFAULT_CAMERA`. Returns it with "file" or "default".
    """
    path = calibration_file(root, extract, resolution)
    if path.is_file():
        params = read_calibration(path)
        try:
            cam = params[f"CAMERA_{camera.upper()}"]
            fx, fy, cx, cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))
            baseline = float(params["CAMERA_LEFT2RIGHT_POSE"]["pose_quaternion"].strip("[]").split()[0])
        except (KeyError, ValueError, IndexError) as exc:
            raise InputError(f"{path}: cannot read {camera} camera parameters ({exc})") from None
        origin = "file"
    elif resolution in DEFAULT_CAMERA:
        fx, fy, cx, cy, baseline = DEFAULT_CAMERA[resolution]
        origin = "default"
    else:
        raise InputError(f"{path}: calibration file not found and no default intrinsics for {resolution}")
    projection = np.array([[fx, 0.0, cx, 0.0], [0.0, fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
    if camera == "right":
        projection[0, 3] = -fx * baseline
    return projection, origin


def stereo_frames(folder: Path, allow_unpaired: bool = False) -> tuple[np.ndarray, list[Path], list[Path]]:
    """Image folder of an extract -> (times (N,) s, N left paths, N right paths) in time order.

    InputError on a missing folder, files not named img_CAMERA1_<time>_left|right.jpg, or (unless
    `allow_unpaired`, which drops them) an image whose stereo partner is missing.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: image folder not found")
    sides: dict[str, dict[str, Path]] = {"left": {}, "right": {}}
    extra = []
    for path in sorted(folder.iterdir()):
        match = _IMAGE_NAME.fullmatch(path.name)
        if match and path.is_file():
            sides[match[2]][match[1]] = path
        else:
            extra.append(path.name)
    if extra:
        raise InputError(f"{folder}: unexpected files {extra[:3]}{' ...' if len(extra) > 3 else ''}")
    left, right = sides["left"], sides["right"]
    missing = sorted([f"img_CAMERA1_{t}_right.jpg" for t in set(left) - set(right)]
                     + [f"img_CAMERA1_{t}_left.jpg" for t in set(right) - set(left)])
    if missing and not allow_unpaired:
        raise InputError(f"{folder}: {len(missing)} images missing their stereo partner, e.g. {missing[:3]}")
    stamps = sorted(set(left) & set(right), key=float)
    if not stamps:
        raise InputError(f"{folder}: no stereo frames img_CAMERA1_<time>_left.jpg / _right.jpg")
    return np.array([float(t) for t in stamps]), [left[t] for t in stamps], [right[t] for t in stamps]


def _extract_id(extract: str | int) -> str:
    ids = download.sequence_ids([extract], EXTRACTS, "Malaga extract")
    return ids[0]


def open_malaga_sequence(root: Path, extract: str, poses_dir: Path | None = None, camera: str = "left",
                         resolution: str = "1024x768", allow_unpaired: bool = False) -> RawSequence:
    """Validated Malaga extract `extract` ("01".."15") under `root` as a RawSequence.

    Frames are the stereo pairs in time order; times are the Unix times in the file names (s),
    fps 20. Poses: ``<poses_dir>/NN.txt`` (required to exist when `poses_dir` is given), else
    ``<root>/poses/NN.txt`` when present, else None; their count must equal the frame count.
    camera: "left" or "right" (projection matrix with the baseline, as KITTI's P1).
    """
    root, extract = Path(root), _extract_id(extract)
    if camera not in ("left", "right"):
        raise InputError(f"unknown Malaga camera {camera!r} (choose left or right)")
    folder = root / extract_folder(extract)
    if not folder.is_dir():
        found = sorted(p.name[-2:] for p in root.glob(extract_folder("??")) if p.is_dir()) if root.is_dir() else []
        raise InputError(f"{folder}: Malaga extract {extract} not found (found: {', '.join(found) or 'none'})")
    images = image_folder(root, extract, resolution)
    times, left, right = stereo_frames(images, allow_unpaired)
    paths = left if camera == "left" else right
    pose_file = (Path(poses_dir) if poses_dir is not None else root / "poses") / f"{extract}.txt"
    poses = read_poses(pose_file) if poses_dir is not None or pose_file.exists() else None
    if poses is not None and len(poses) != len(paths):
        raise InputError(f"{pose_file}: {len(poses)} poses for {len(paths)} stereo frames in {images} "
                         "(a pose file of another extract?)")
    projection, origin = camera_projection(root, extract, camera, resolution)
    return RawSequence(
        dataset="malaga", name=extract, image_paths=paths, times=times, camera=projection, fps=FPS,
        poses=poses, source=str(images), extra={"camera": camera, "resolution": resolution, "calibration": origin},
    )


def import_malaga(source: Path, target: Path, extracts: Iterable[str | int] | None = None,
                  poses_dir: Path | None = None, mode: str = "link", resolution: str = "1024x768",
                  allow_unpaired: bool = False) -> list[str]:
    """Validate Malaga extracts under `source` and link or copy them, with their poses, into `target`.

    extracts: default the LS-VO ones (train + test). Each is validated first (`open_malaga_sequence`
    for both cameras, every image's end marker); nothing is written unless all pass. Malaga's own
    layout is kept: mode "link" makes ``<target>/malaga-urban-dataset-extract-NN`` a symlink to the
    source folder; "copy" copies its image folder and calibration file. Pose files go to
    ``<target>/poses/NN.txt`` (linked or copied). When `source` is `target` (after
    `download_malaga`) only the pose files are installed. Returns the extract ids imported.
    """
    download.check_mode(mode)
    source, target = Path(source), Path(target)
    ids = sorted({_extract_id(e) for e in (TRAIN_EXTRACTS + TEST_EXTRACTS if extracts is None else extracts)})
    in_place = target.exists() and target.resolve() == source.resolve()
    opened = [open_malaga_sequence(source, e, poses_dir, "left", resolution, allow_unpaired) for e in ids]
    for seq in opened:
        right = open_malaga_sequence(source, seq.name, poses_dir, "right", resolution, allow_unpaired)
        download.check_images(seq.image_paths + right.image_paths)
    with download.staging(target) as tmp:
        units = []
        for seq in opened:
            pose_file = (Path(poses_dir) if poses_dir is not None else source / "poses") / f"{seq.name}.txt"
            if seq.poses is not None and pose_file.resolve() != (target / "poses" / pose_file.name).resolve():
                download.place_file(pose_file, tmp / "poses" / pose_file.name, mode)
                units.append(f"poses/{pose_file.name}")
            if in_place:
                continue
            unit = extract_folder(seq.name)
            if mode == "link":
                download.place_file(source / unit, tmp / unit, mode)
            else:
                for path in (image_folder(source, seq.name, resolution),
                             calibration_file(source, seq.name, resolution)):
                    if path.exists():
                        download.place_file(path, tmp / unit / path.name, mode)
            units.append(unit)
        download.install(tmp, target, units)
    return ids


def _malaga_place(extract: str) -> Callable[[str], download.MemberPlace | None]:
    """Members of an extract's archive -> under its extract folder (added if the archive lacks it)."""
    folder = extract_folder(extract)

    def place(name: str) -> download.MemberPlace | None:
        if name.endswith("/"):
            return None
        path = name if name.split("/", 1)[0] == folder else f"{folder}/{name}"
        return extract, folder, path

    return place


def download_malaga(target: Path, extracts: Iterable[str | int] | None = None, poses_dir: Path | None = None,
                    progress: bool = True, base_url: str = MALAGA_BASE_URL, keep_archives: bool = False,
                    retries: int = 3, resolution: str = "1024x768", allow_unpaired: bool = False) -> list[str]:
    """Download Malaga extracts (``<base_url>malaga-urban-dataset-extract-NN.zip``) into `target`.

    Same machinery as KITTI (`download.install_archive`: resume, size and manifest sha256 checks,
    safe extraction; zip or tar). Each extract is then validated with `open_malaga_sequence`; with
    `poses_dir`, its pose files are validated and copied to ``<target>/poses``. Returns the ids.
    """
    target = Path(target)
    ids = sorted({_extract_id(e) for e in (TRAIN_EXTRACTS + TEST_EXTRACTS if extracts is None else extracts)})
    for extract in ids:
        download.install_archive(target, f"{base_url}{extract_folder(extract)}.zip", _malaga_place(extract), {extract},
                                 progress=progress, retries=retries, keep_archives=keep_archives)
    if poses_dir is not None:
        return import_malaga(target, target, ids, poses_dir, "copy", resolution, allow_unpaired)
    for extract in ids:
        open_malaga_sequence(target, extract, None, "left", resolution, allow_unpaired)
    return ids
