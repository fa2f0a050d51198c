"""Frame store: one HDF5 file per sequence with the resized images and their poses.

Layout (readable with plain h5py)::

    images  (N, H, W, C) uint8, one frame per chunk (fast random reads), C = 3 (RGB) or 1 (grey)
    poses   (N, 3, 4) float64 camera-to-world (NaN when the dataset has no ground truth)
    times   (N,) float64 seconds
    K       (3, 3) float64 intrinsics scaled to the stored size
    frames  (N,) int64 index of each stored frame in the source sequence
    attrs   dataset, sequence, source, width, height, color, fps, native_width, native_height, ...
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from pipeline.datasets.sequence import RawSequence, read_image
from pipeline.errors import InputError
from pipeline.geometry import scale_intrinsics
from pipeline.imaging import resize
from pipeline.io import atomic_path

ImageTransform = Callable[[np.ndarray], np.ndarray]


def write_frame_store(
    out: Path,
    sequence: RawSequence,
    width: int,
    height: int,
    color: bool,
    frames: Sequence[int] | None = None,
    transform: ImageTransform | None = None,
    transform_at: str = "native",
    attrs: dict | None = None,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Read, validate and resize `sequence` (or only `frames` of it) into an HDF5 frame store.

    transform (e.g. the blur of a variant) is applied at native resolution before resizing
    (transform_at="native") or to the resized image ("resized"). All source images must share one size; a different size, a corrupt file or a pose
    count mismatch raises InputError naming the file. Written atomically.
    """
    import h5py

    frames = list(range(len(sequence))) if frames is None else [int(f) for f in frames]
    if not frames:
        raise InputError(f"{sequence.source}: no frames selected")
    if sequence.poses is not None and len(sequence.poses) != len(sequence):
        raise InputError(f"{sequence.source}: {len(sequence.poses)} poses for {len(sequence)} images")
    if transform_at not in ("native", "resized"):
        raise ValueError(f"transform_at must be 'native' or 'resized', got {transform_at!r}")
    channels = 3 if color else 1
    native_size = None
    with atomic_path(out) as tmp:
        with h5py.File(tmp, "w") as h5:
            images = h5.create_dataset("images", (len(frames), height, width, channels), np.uint8,
                                       chunks=(1, height, width, channels))
            for row, index in enumerate(frames):
                path = sequence.image_paths[index]
                image = read_image(path, color)
                if native_size is None:
                    native_size = image.shape[:2]
                elif image.shape[:2] != native_size:
                    raise InputError(
                        f"{path}: image size {image.shape[1]}x{image.shape[0]} differs from the sequence's "
                        f"{native_size[1]}x{native_size[0]}"
                    )
                if transform is not None and transform_at == "native":
                    image = transform(image).reshape(image.shape)
                image = resize(image, width, height)
                if transform is not None and transform_at == "resized":
                    image = transform(image).reshape(image.shape)
                images[row] = image
                if progress:
                    progress(1)
            poses = np.full((len(frames), 3, 4), np.nan) if sequence.poses is None else sequence.poses[frames, :3, :]
            h5["poses"] = poses
            h5["times"] = sequence.times[frames]
            h5["frames"] = np.asarray(frames, dtype=np.int64)
            native_h, native_w = native_size
            h5["K"] = scale_intrinsics(sequence.camera[:, :3], width / native_w, height / native_h)
            h5.attrs.update({
                "dataset": sequence.dataset, "sequence": sequence.name, "source": sequence.source,
                "width": width, "height": height, "color": color, "fps": sequence.fps,
                "native_width": native_w, "native_height": native_h, "has_poses": sequence.poses is not None,
                **(attrs or {}),
            })
    return Path(out)


class FrameStore:
    """Read access to one frame store. Images are read lazily, one frame per chunk."""

    def __init__(self, path: str | Path):
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: frame store not found (run `lsvo prepare` first)")
        try:
            self._h5 = h5py.File(self.path, "r")
        except OSError:
            raise InputError(f"{self.path}: not a readable HDF5 frame store") from None
        missing = [k for k in ("images", "poses", "times", "K", "frames") if k not in self._h5]
        if missing:
            raise InputError(f"{self.path}: frame store lacks {', '.join(missing)}")
        self.images = self._h5["images"]
        self.poses: np.ndarray = self._h5["poses"][()]
        self.times: np.ndarray = self._h5["times"][()]
        self.K: np.ndarray = self._h5["K"][()]
        self.frames: np.ndarray = self._h5["frames"][()]
        self.attrs: dict = dict(self._h5.attrs)

    def __len__(self) -> int:
        return len(self.images)

    @property
    def size(self) -> tuple[int, int]:
        """(height, width) of the stored images."""
        return tuple(self.images.shape[1:3])

    def read(self, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        """Images at the given rows, (n, H, W, C) uint8, in the order asked."""
        out = np.empty((len(rows),) + self.images.shape[1:], np.uint8)
        for i, row in enumerate(rows):
            self.images.read_direct(out, np.s_[int(row)], np.s_[i])
        return out

    def close(self) -> None:
        self._h5.close()

    def __enter__(self) -> FrameStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
