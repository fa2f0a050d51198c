"""Stage `baseline`: geometric monocular VO and the trivial references on every test variant.

Writes data/predictions/<dataset>/references/{geometric,zero,constant}/NN_<variant>.txt and
status.json (per geometric run: failed, reason, stats). A failed geometric run writes no trajectory:
the report shows "fail", as the paper's tables do.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import numpy as np

from pipeline import experiments
from pipeline.config import Params
from pipeline.datasets.kitti import write_poses
from pipeline.frames import FrameStore
from pipeline.geometry import pair_targets
from pipeline.io import atomic_path, map_per_core
from pipeline.references.geometric import VoOptions, run_variant
from pipeline.references.status import STATUS_NAME, RunStatus, write_status
from pipeline.references.trivial import constant_velocity, zero_motion
from pipeline.variants import VARIANTS, blur_radius, gaussian_blur, read_index, select, subsample
from stages.common import log, open_sequences, progress_bar

WALL_TIME_STATS = ("seconds", "ms_per_frame")  # left out of status.json so that reruns give identical files


def mean_training_target(params: Params, step: int) -> np.ndarray:
    """Mean pose target of all step-k pairs of the training sequences (the constant-velocity model)."""
    spec = params.train_data
    targets = []
    for sequence in spec.train:
        with FrameStore(experiments.frame_store(spec.name, sequence)) as store:
            rows = np.asarray(subsample(len(store), step))
            targets.append(pair_targets(store.poses, np.stack([rows[:-1], rows[1:]], axis=1)))
    if not targets:
        raise ValueError(f"dataset {spec.name} has no training sequences for the constant-velocity reference")
    return np.concatenate(targets).mean(axis=0)


def run(params: Params) -> None:
    spec, blur, settings = params.test_data, params.blur, params.baseline
    options = VoOptions.from_settings(dataclasses.asdict(settings.vo))
    index = select(read_index(experiments.variant_index(spec.name)), experiments.indexed_variants(experiments.TEST_VARIANTS),
                   spec.test)
    sequences = {s.name: s for s in open_sequences(spec) if s.name in spec.test}
    means = {step: mean_training_target(params, step) for step in sorted({VARIANTS[v].step for v in experiments.TEST_VARIANTS})}
    with atomic_path(experiments.references_dir(spec.name)) as out, \
            progress_bar(len(sequences) * len(experiments.TEST_VARIANTS), "geometric VO") as advance:

        def references(name: str, variant: str) -> RunStatus:
            """Write the three references of one test group; returns its geometric run's status."""
            entry = index[f"{name}_{VARIANTS[variant].unblurred}"]
            with FrameStore(experiments.frame_store(spec.name, name)) as store:
                native_width = int(store.attrs["native_width"])
                frames = store.frames[entry["frames"]]
                first = store.poses[entry["frames"][0]]
            group = f"{name}_{variant}"
            write_poses(out / "zero" / f"{group}.txt", zero_motion(len(frames), first))
            write_poses(out / "constant" / f"{group}.txt", constant_velocity(len(frames), means[entry["step"]], first))
            # the geometric VO runs on native frames: the native radius, whichever size the networks' frames were blurred at
            radius = blur_radius(blur.radius, blur.reference_width, native_width)
            transform = partial(gaussian_blur, radius=radius) if VARIANTS[variant].blurred else None
            result = run_variant(sequences[name], frames, transform, scale=settings.scale,
                                 camera_height=settings.camera_height, options=options)
            if not result.failed:
                write_poses(out / "geometric" / f"{group}.txt", result.poses)
            log.info("geometric VO %s: %s", group, f"fail ({result.reason})" if result.failed else "ok")
            advance()
            stats = {k: v for k, v in result.stats.items() if k not in WALL_TIME_STATS}
            return RunStatus(result.failed, result.reason, stats)

        # One run per core: OpenCV's tracking and RANSAC release the GIL (28 -> 21.5 s for 9 runs on 2 cores).
        groups = [(name, variant) for name in sequences for variant in experiments.TEST_VARIANTS]
        status = dict(zip((f"{n}_{v}" for n, v in groups), map_per_core(lambda group: references(*group), groups)))
        write_status(out / STATUS_NAME, status)
