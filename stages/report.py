"""Stage `report`: the paper's Table II/III and figures from the evaluations and trajectories."""

from __future__ import annotations

import json

from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.ground_truth import read_trajectories, variant_ground_truth
from pipeline.evaluation.kitti_metric import read_evaluation
from pipeline.evaluation.report import FAIL, RunResult, build_report
from stages.common import log


def run(params: Params) -> None:
    spec, train = params.test_data, params.train
    gt = variant_ground_truth(experiments.variant_index(spec.name), spec.test, experiments.TEST_VARIANTS)
    results = []
    for item in experiments.scored(spec.name, train.flows, train.archs, train.seeds):
        if json.loads(item.evaluation.read_text()).get("failed"):
            results.append(RunResult(item.label, item.variant, FAIL))
            continue
        results.append(RunResult(item.label, item.variant, read_evaluation(item.evaluation),
                                 read_trajectories(item.predictions, gt[item.variant], item.variant)))
    paths = build_report(results, experiments.report_dir(spec.name), spec.name,
                         f"LS-VO reproduction on {spec.name} ({params.profile} profile)")
    log.info("report: %s", ", ".join(str(p) for p in paths.values()))
