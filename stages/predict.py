"""Stage `predict`: trajectories of a trained network on the test groups it is evaluated on."""

from __future__ import annotations

from pipeline.config import DATA, Params
from pipeline.datasets.kitti import write_poses
from pipeline.frames import FrameStore
from pipeline.io import atomic_path
from pipeline.predict import Predictor
from stages.common import TESTS, log, parse_run, store_path


def run(params: Params, run_name: str) -> None:
    flow, _, training = parse_run(run_name)
    spec, train_spec = params.dataset(), params.train_dataset
    predictor = Predictor.load(DATA / "models" / train_spec.name / run_name / "model.pt")
    with atomic_path(DATA / "predictions" / spec.name / run_name) as out:
        for variant in TESTS[training]:
            for sequence in spec.test:
                with FrameStore(spec.frame_store(sequence)) as store:
                    # every variant starts at frame 0; without ground truth the trajectory starts at identity
                    first = store.poses[0] if store.attrs.get("has_poses", True) else None
                group = f"{sequence}_{variant}"
                poses = predictor.trajectory(store_path(spec, flow, variant), group, first_pose=first)
                write_poses(out / f"{group}.txt", poses)
                log.info("predict %s %s: %d poses", run_name, group, len(poses))
