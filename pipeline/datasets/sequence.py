"""A raw image sequence as any dataset reader returns it, and the one image reader.

Readers (KITTI, Malaga, the synthetic world, which writes KITTI layout) produce a `RawSequence`;
`pipeline.frames` turns it into a frame store without knowing where it came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.errors import InputError

# What a complete file of each format ends with (PNG: the IEND chunk, JPEG: the EOI marker).
IMAGE_END = {".png": b"IEND\xaeB`\x82", ".jpg": b"\xff\xd9", ".jpeg": b"\xff\xd9"}


def check_image_end(path: Path, tail: bytes) -> None:
    """InputError unless `tail` (the file's last bytes) holds the end marker of the file's format.

    OpenCV decodes a truncated PNG or JPEG partially with only a warning: this catches it.
    """
    end = IMAGE_END.get(Path(path).suffix.lower())
    if not tail or (end is not None and end not in tail):
        raise InputError(f"{path}: truncated or corrupt image (no end marker)")


@dataclass(frozen=True)
class RawSequence:
    """One sequence of images with its poses, timestamps and camera.

    image_paths: N image files in frame order. poses: (N, 4, 4) camera-to-world, or None when the
    dataset has no ground truth. times: (N,) seconds. camera: (3, 4) projection matrix of the
    images' camera at native resolution. fps: nominal frame rate.
    """

    dataset: str
    name: str
    image_paths: list[Path]
    times: np.ndarray
    camera: np.ndarray
    fps: float
    poses: np.ndarray | None = None
    source: str = ""
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.image_paths)


def read_image(path: Path, color: bool) -> np.ndarray:
    """Read one image as uint8 (H, W, 3) RGB when `color`, else (H, W, 1) grey.

    Raises InputError for missing, unreadable or truncated files (`check_image_end`).
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read image ({exc.strerror})") from None
    check_image_end(path, data[-64:])
    flag = cv2.IMREAD_COLOR if color else cv2.IMREAD_GRAYSCALE
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if image is None:
        raise InputError(f"{path}: corrupt or unsupported image")
    if color:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return image[..., None]
