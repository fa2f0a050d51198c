"""Render synthetic sequences to disk in the KITTI odometry layout, plus GT depth.

Per sequence ``NN`` under `root`::

    sequences/NN/image_2/000000.png ...   colour left camera, RGB PNG (the rendered camera)
    sequences/NN/times.txt                 k / 10 s
    sequences/NN/calib.txt                 P0..P3; P2 = [K | 0] is the rendered camera
    sequences/NN/gt_depth.h5               see groundtruth.py
    poses/NN.txt                           camera-to-world of image_2, pose 0 = identity

The poses are those of the image_2 camera itself (KITTI's are of image_0, 6 cm to its right), so
GT flow from depth + poses is exact for the images. P0, P1, P3 carry KITTI's stereo offsets relative
to it (cam0 0.06 m right, cam1 0.60 m, cam3 0.54 m). Same arguments -> byte-identical files.
"""

from __future__ import annotations

import sys
import time
import zlib
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import FPS, write_calib, write_poses, write_times
from pipeline.datasets.synthetic.groundtruth import DEPTH_FILE
from pipeline.datasets.synthetic.motion import Trajectory, generate_trajectory
from pipeline.datasets.synthetic.render import camera_matrix, render_frame
from pipeline.datasets.synthetic.scene import build_scene
from pipeline.geometry import invert
from pipeline.io import atomic_path, map_per_process

DEFAULT_SEQUENCES = tuple(f"{i:02d}" for i in range(11))
PNG_COMPRESSION = 1
DEPTH_GZIP = 4
# x position (m) of KITTI's cameras relative to image_2, the rendered camera.
CAMERA_X = {"P0": 0.06, "P1": 0.60, "P2": 0.0, "P3": 0.54}


def calibration(width: int, height: int) -> dict[str, np.ndarray]:
    """KITTI-style projection matrices P0..P3 (3, 4) at (width, height); P2 = [K | 0]."""
    K = camera_matrix(width, height)
    out = {}
    for name, x in CAMERA_X.items():
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[0, 3] = -K[0, 0] * x
        out[name] = P
    return out


def sequence_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of sequence `name`: independent of the other sequences and of the order they render in."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def _style(name: str) -> int:
    return int(name) if name.isdigit() else zlib.crc32(name.encode())


def sequence_trajectory(name: str, frames: int = 240, seed: int = 0) -> Trajectory:
    """The drive of sequence `name` (what render_sequence renders), without rendering anything."""
    return generate_trajectory(frames, sequence_rng(seed, name), style=_style(name), fps=FPS)


def render_sequence(root: Path, name: str, frames: int = 240, width: int = 620, height: int = 188, seed: int = 0,
                    supersample: int = 2, progress: bool = False) -> None:
    """Render sequence `name` into `root` (layout above); its folder and pose file are written atomically."""
    import cv2
    import h5py

    if frames < 2 or width < 8 or height < 8:
        raise ValueError(f"need frames >= 2 and a size of at least 8x8, got {frames} frames {width}x{height}")
    start = time.perf_counter()
    root = Path(root)
    rng = sequence_rng(seed, name)
    trajectory = generate_trajectory(frames, rng, style=_style(name), fps=FPS)
    scene = build_scene(trajectory, rng)  # the same generator, continued: world follows the path
    calib = calibration(width, height)
    K = calib["P2"][:, :3]
    with atomic_path(root / "sequences" / name) as folder:
        (folder / "image_2").mkdir(parents=True)
        with h5py.File(folder / DEPTH_FILE, "w") as h5:
            depth = h5.create_dataset("depth", (frames, height, width), np.float16, chunks=(1, height, width),
                                      compression="gzip", compression_opts=DEPTH_GZIP, shuffle=True,
                                      track_times=False)
            depth.attrs["units"] = "m, z-depth of the pixel centre; inf = sky"
            depth.attrs["K"] = K
            for k, pose in enumerate(trajectory.poses):
                image, depth_k = render_frame(scene, pose, K, width, height, supersample)
                depth[k] = depth_k
                ok = cv2.imwrite(str(folder / "image_2" / f"{k:06d}.png"), image[..., ::-1],
                                 [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
                if not ok:
                    raise OSError(f"{folder / 'image_2'}: cannot write frame {k}")
        write_times(folder / "times.txt", np.arange(frames) / FPS)
        write_calib(folder / "calib.txt", calib)
    # KITTI's convention: the file's poses are in the first camera's frame (pose 0 = identity); the
    # renderer's are in the road's frame (the camera pitched to the road): the same relative motions.
    write_poses(root / "poses" / f"{name}.txt", invert(trajectory.poses[0]) @ trajectory.poses)
    if progress:
        seconds = time.perf_counter() - start
        print(f"synthetic {name}: {frames} frames {width}x{height} in {seconds:.1f} s "
              f"({1e3 * seconds / frames:.0f} ms/frame)", file=sys.stderr, flush=True)


def render_dataset(root: Path, sequences: Sequence[str] = DEFAULT_SEQUENCES, frames: int | Mapping[str, int] = 240,
                   width: int = 620, height: int = 188, seed: int = 0, workers: int = 1, progress: bool = True,
                   supersample: int = 2) -> None:
    """Render all `sequences` into `root`, replacing it atomically (built in a temporary folder).

    frames: per sequence ({name: frames}) or one count for all. workers > 1 renders sequences in
    parallel processes (spawn start method), the longest first. Every sequence has its own world
    and appearance.
    """
    counts = {name: frames[name] if isinstance(frames, Mapping) else frames for name in sequences}
    order = sorted(sequences, key=lambda name: -counts[name])
    with atomic_path(Path(root)) as tmp:
        tmp.mkdir(parents=True)
        job = partial(_render_into, tmp, width=width, height=height, seed=seed, supersample=supersample,
                      progress=progress)
        map_per_process(job, [(name, counts[name]) for name in order], workers)


def _render_into(root: Path, sequence: tuple[str, int], **kwargs) -> None:
    """Render one (name, frames) sequence into `root` (a worker of render_dataset)."""
    import cv2

    cv2.setNumThreads(1)
    name, frames = sequence
    render_sequence(root, name, frames=frames, **kwargs)
