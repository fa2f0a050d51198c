"""Render synthetic sequences to disk in the KITTI odometry layout, plus GT depth.

Per sequence ``NN`` under `root`::

    sequences/NN/<camera>/000000.png ...  the rendered camera: image_0 grey left (KITTI's reference
                                          camera, the default), or image_2 colour left; 8-bit PNG
    sequences/NN/times.txt                 k / 10 s
    sequences/NN/calib.txt                 P0..P3; the rendered camera's is [K | 0]
    sequences/NN/gt_depth.h5               see groundtruth.py
    poses/NN.txt                           camera-to-world of the rendered camera, pose 0 = identity

The poses are those of the rendered camera itself (KITTI's are of image_0), so GT flow from depth +
poses is exact for the images. The other P rows carry KITTI's stereo offsets relative to it (cam1 0.54
m right of cam0, cam2 0.06 m left, cam3 0.48 m right). The frames come through the sequence's camera
(sensor.py: auto-exposure, clipping, noise). Same arguments -> byte-identical files.
"""

from __future__ import annotations

import sys
import time
import zlib
from collections.abc import Collection, Mapping, Sequence
from functools import partial
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import CAMERAS, FPS, write_calib, write_poses, write_times
from pipeline.datasets.synthetic.groundtruth import DEPTH_FILE
from pipeline.datasets.synthetic.motion import Trajectory, generate_trajectory
from pipeline.datasets.synthetic.render import camera_matrix, render_linear
from pipeline.datasets.synthetic.scene import build_scene
from pipeline.datasets.synthetic.sensor import AutoExposure, capture
from pipeline.errors import InputError
from pipeline.geometry import invert
from pipeline.io import atomic_path, map_per_process

DEFAULT_SEQUENCES = tuple(f"{i:02d}" for i in range(11))
PNG_COMPRESSION = 1
DEPTH_GZIP = 4
# x position (m) of KITTI's cameras relative to image_0.
CAMERA_X = {"P0": 0.0, "P1": 0.54, "P2": -0.06, "P3": 0.48}
DEFAULT_CAMERA = "image_0"


def calibration(width: int, height: int, camera: str = DEFAULT_CAMERA) -> dict[str, np.ndarray]:
    """KITTI-style projection matrices P0..P3 (3, 4) at (width, height); the rendered camera's is [K | 0]."""
    K = camera_matrix(width, height)
    origin = CAMERA_X[_projection(camera)]
    out = {}
    for name, x in CAMERA_X.items():
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[0, 3] = -K[0, 0] * (x - origin)
        out[name] = P
    return out


def _projection(camera: str) -> str:
    if camera not in CAMERAS:
        raise InputError(f"unknown camera {camera!r}: one of {', '.join(CAMERAS)}")
    return CAMERAS[camera][0]


def sequence_rng(seed: int, name: str) -> np.random.Generator:
    """The generator of sequence `name`: independent of the other sequences and of the order they render in."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def _style(name: str) -> int:
    return int(name) if name.isdigit() else zlib.crc32(name.encode())


def sequence_trajectory(name: str, frames: int = 240, seed: int = 0, mirrored: bool = False) -> Trajectory:
    """The drive of sequence `name` (what render_sequence renders), without rendering anything."""
    return generate_trajectory(frames, sequence_rng(seed, name), style=_style(name), fps=FPS, mirrored=mirrored)


def net_turn_deg(trajectory: Trajectory) -> float:
    """How far a drive turns in all, right positive (deg): its yaw rate integrated over the frames."""
    return float(np.degrees(np.sum(trajectory.yaw_rate[:-1]) / FPS))


def turn_balanced(turns: Mapping[str, float]) -> frozenset[str]:
    """The drives to render mirrored, of drives with net turns `turns` ({name: deg, `net_turn_deg`}), so
    that their net turns nearly cancel.

    A set of short drives turns more one way than the other by chance (quick training 00-06: +259 deg,
    one drive alone +256), a habit a network could learn and lean by on every straight.
    Greedy partition: the drives by decreasing |net turn| (then name), each mirrored when that brings the
    running sum closer to zero, so the sum ends within the last drive's turn of zero, usually nearer.
    Only the turn directions change; every drive keeps its speeds, stops and right-hand traffic."""
    total, mirrored = 0.0, set()
    for name in sorted(turns, key=lambda n: (-abs(turns[n]), n)):
        if abs(total - turns[name]) < abs(total + turns[name]):
            mirrored.add(name)
            total -= turns[name]
        else:
            total += turns[name]
    return frozenset(mirrored)


def render_sequence(root: Path, name: str, frames: int = 240, width: int = 620, height: int = 188, seed: int = 0,
                    supersample: int = 2, progress: bool = False, camera: str = DEFAULT_CAMERA,
                    mirrored: bool = False) -> None:
    """Render sequence `name` into `root` (layout above); its folder and pose file are written atomically.
    mirrored: its drive's turns the other way (`generate_trajectory`)."""
    import cv2
    import h5py

    if frames < 2 or width < 8 or height < 8:
        raise ValueError(f"need frames >= 2 and a size of at least 8x8, got {frames} frames {width}x{height}")
    start = time.perf_counter()
    root = Path(root)
    rng = sequence_rng(seed, name)
    trajectory = generate_trajectory(frames, rng, style=_style(name), fps=FPS, mirrored=mirrored)
    scene = build_scene(trajectory, rng)  # the same generator, continued: world follows the path
    calib = calibration(width, height, camera)
    K = calib[_projection(camera)][:, :3]
    grey = not CAMERAS[camera][1]
    exposure, shadow = AutoExposure(scene.sensor), None
    with atomic_path(root / "sequences" / name) as folder:
        (folder / camera).mkdir(parents=True)
        with h5py.File(folder / DEPTH_FILE, "w") as h5:
            depth = h5.create_dataset("depth", (frames, height, width), np.float16, chunks=(1, height, width),
                                      compression="gzip", compression_opts=DEPTH_GZIP, shuffle=True,
                                      track_times=False)
            depth.attrs["units"] = "m, z-depth of the pixel centre; inf = sky"
            depth.attrs["K"] = K
            for k, pose in enumerate(trajectory.poses):
                linear, depth[k], shadow = render_linear(scene, pose, K, width, height, supersample, shadow)
                image = capture(linear, scene.sensor, exposure(linear), grey, frame=k)
                ok = cv2.imwrite(str(folder / camera / f"{k:06d}.png"), image if grey else image[..., ::-1],
                                 [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
                if not ok:
                    raise OSError(f"{folder / camera}: cannot write frame {k}")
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
                   supersample: int = 2, camera: str = DEFAULT_CAMERA, mirrored: Collection[str] = ()) -> None:
    """Render all `sequences` into `root`, replacing it atomically (built in a temporary folder).

    frames: per sequence ({name: frames}) or one count for all. workers > 1 renders sequences in
    parallel processes (spawn start method), the longest first. Every sequence has its own world
    and appearance. mirrored: the sequences whose drives turn the other way (`turn_balanced`).
    """
    counts = {name: frames[name] if isinstance(frames, Mapping) else frames for name in sequences}
    order = sorted(sequences, key=lambda name: -counts[name])
    with atomic_path(Path(root)) as tmp:
        tmp.mkdir(parents=True)
        job = partial(_render_into, tmp, width=width, height=height, seed=seed, supersample=supersample,
                      progress=progress, camera=camera)
        map_per_process(job, [(name, counts[name], name in mirrored) for name in order], workers)


def _render_into(root: Path, sequence: tuple[str, int, bool], **kwargs) -> None:
    """Render one (name, frames, mirrored) sequence into `root` (a worker of render_dataset)."""
    import cv2

    cv2.setNumThreads(1)
    name, frames, mirrored = sequence
    render_sequence(root, name, frames=frames, mirrored=mirrored, **kwargs)
