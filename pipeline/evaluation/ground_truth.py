"""Ground truth and estimates of the test variants, read for scoring: the poses at each variant's kept frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.frames import FrameStore
from pipeline.geometry import to_homogeneous
from pipeline.variants import VARIANTS, read_index, select


def variant_ground_truth(index_file: Path, sequences: Sequence[str],
                         variants: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {sequence: (N, 4, 4) GT poses at the kept frames}} from a variants index.json;
    a blurred variant (d2blur) keeps its unblurred variant's frames."""
    unblurred = sorted({VARIANTS[v].unblurred for v in variants})
    gt: dict[str, dict[str, np.ndarray]] = {v: {} for v in variants}
    for entry in select(read_index(index_file), unblurred, sequences).values():
        with FrameStore(entry["frame_store"]) as store:
            if not store.attrs.get("has_poses", True):
                raise InputError(f"{store.path}: no ground-truth poses to evaluate against")
            poses = to_homogeneous(store.poses[entry["frames"]])
        for variant in variants:
            if VARIANTS[variant].unblurred == entry["variant"]:
                gt[variant][entry["sequence"]] = poses
    return gt


def read_trajectories(folder: Path, gt: dict[str, np.ndarray],
                      variant: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{sequence: (GT, estimate)} of one predictions folder (<seq>_<variant>.txt files) on one variant."""
    pairs = {}
    for sequence, poses in gt.items():
        path = folder / f"{sequence}_{variant}.txt"
        if not path.is_file():
            raise InputError(f"{path}: prediction missing (run the predict stage)")
        pairs[sequence] = (poses, read_poses(path))
    return pairs
