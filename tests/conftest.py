"""Shared fixtures: a tiny KITTI-layout dataset built on the fly, and the shared real data."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("CI", "1")  # no progress bars in tests

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT.parent / "shared" / "reference"


def set_param(params: dict, dotted: str, value) -> None:
    """params["a"]["b"] = value for dotted "a.b"."""
    *path, key = dotted.split(".")
    for part in path:
        params = params[part]
    params[key] = value


def params_yaml(overrides: dict) -> str:
    """The project's params.yaml text with `overrides` ({"synth.frames": 60, ...}) set."""
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for dotted, value in overrides.items():
        set_param(params, dotted, value)
    return yaml.safe_dump(params, sort_keys=False)


def train_config(arch: str = "lsvo", **overrides):
    """The project's TrainConfig of `arch` (params.yaml, the one home of its defaults), with `overrides`."""
    import dataclasses

    from pipeline.config import Params
    from pipeline.experiments import Run
    from stages.train import config

    return dataclasses.replace(config(Params.load(ROOT / "params.yaml"), Run("bf", arch, "d1", 0)), **overrides)


@contextmanager
def busy_cpus(count: int = 2, niceness: int = 0) -> Iterator[None]:
    """`count` busy-looping processes at `niceness` for the duration of a with block: the load under which
    results must not change (threads preempted at other moments, other interleavings)."""
    hogs = [subprocess.Popen([sys.executable, "-c", f"import os; os.nice({niceness})\nwhile True: pass"])
            for _ in range(count)]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


@contextmanager
def pretraining_killed_in_step(step: int) -> Iterator[None]:
    """FlowNet pretraining in the block is killed (KeyboardInterrupt) in its `step`-th step, between checkpoints."""
    import pipeline.flow.flownet.pretrain as module

    real, calls = module.multiscale_epe, []

    def crash(*args, **kwargs):
        calls.append(1)
        if len(calls) == step:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    module.multiscale_epe = crash
    try:
        with pytest.raises(KeyboardInterrupt):
            yield
    finally:
        module.multiscale_epe = real


@pytest.fixture(scope="session")
def reference() -> Path:
    if not REFERENCE.is_dir():
        pytest.skip("../shared/reference is not present")
    return REFERENCE


def make_kitti(root: Path, name: str = "00", frames: int = 6, width: int = 64, height: int = 24,
               camera: str = "image_2", seed: int = 0) -> Path:
    """Write a tiny KITTI-layout sequence: textured frames shifting right, straight forward poses."""
    import cv2

    from pipeline.datasets.kitti import write_calib, write_poses, write_times

    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.integers(0, 255, (height, width + frames * 2, 3)).astype(np.uint8), (3, 3), 0)
    folder = root / "sequences" / name
    (folder / camera).mkdir(parents=True, exist_ok=True)
    for k in range(frames):
        image = texture[:, 2 * k: 2 * k + width]
        if camera in ("image_0", "image_1"):
            image = image[..., 0]
        cv2.imwrite(str(folder / camera / f"{k:06d}.png"), image)
    write_times(folder / "times.txt", np.arange(frames) * 0.1)
    camera_matrix = np.array([[0.58 * width, 0, width / 2, 0], [0, 0.58 * width, height / 2, 0], [0, 0, 1, 0]])
    write_calib(folder / "calib.txt", {f"P{i}": camera_matrix for i in range(4)})
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 2, 3] = np.arange(frames) * 1.0
    (root / "poses").mkdir(parents=True, exist_ok=True)
    write_poses(root / "poses" / f"{name}.txt", poses)
    return root


@pytest.fixture
def tiny_kitti(tmp_path: Path) -> Path:
    root = tmp_path / "kitti"
    for name in ("00", "01"):
        make_kitti(root, name, seed=int(name))
    return root
