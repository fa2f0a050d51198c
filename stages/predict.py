"""Stage `predict`: trajectories of one trained run on the test groups it is evaluated on, and run.json
(where and in which precision the network trained and predicted: the report's configuration block)."""

from __future__ import annotations

import json

from pipeline import experiments
from pipeline.config import Params
from pipeline.datasets.kitti import write_poses
from pipeline.frames import FrameStore
from pipeline.io import atomic_path
from pipeline.vo.predict import Predictor
from stages.common import log


def run(params: Params, run_name: str) -> None:
    run_ = experiments.parse_run(run_name)
    spec = params.test_data
    predictor = Predictor.load(experiments.model_dir(params.train_data.name, run_) / "model.pt")
    with atomic_path(experiments.predictions_dir(spec.name, run_)) as out:
        for variant in run_.test_variants:
            for sequence in spec.test:
                with FrameStore(experiments.frame_store(spec.name, sequence)) as store:
                    # every variant starts at frame 0; without ground truth the trajectory starts at identity
                    first = store.poses[0] if store.attrs.get("has_poses", True) else None
                group = f"{sequence}_{variant}"
                poses = predictor.trajectory(str(experiments.flow_store(spec.name, run_.flow, variant)), group,
                                             first_pose=first)
                write_poses(out / f"{group}.txt", poses)
                log.info("predict %s %s: %d poses", run_name, group, len(poses))
        (out / "run.json").write_text(json.dumps(predictor.provenance(), indent=1) + "\n")
