"""Stage `report`: the paper's Table II/III and figures from the evaluations and trajectories."""

from __future__ import annotations

import json

from pipeline.config import DATA, Params
from pipeline.datasets.kitti import read_poses
from pipeline.evaluation.kitti_metric import read_evaluation
from pipeline.evaluation.report import FAIL, RunResult, build_report
from stages.common import log
from stages.evaluate import ground_truth, methods, prediction_file

COLUMNS = {"references/geometric": "geometric", "references/zero": "zero motion",
           "references/constant": "constant velocity"}
NETWORKS = {"stvo": "ST-VO", "lsvo": "LS-VO"}
FLOWS = {"bf": "BF", "flownet": "Flow", "dis": "DIS"}


def column(method: str) -> str:
    """'bf-lsvo-d1d3' -> 'LS-VO (BF)'; references keep their names."""
    if method in COLUMNS:
        return COLUMNS[method]
    flow, arch, _ = method.split("-")
    return f"{NETWORKS[arch]} ({FLOWS.get(flow, flow)})"


def run(params: Params) -> None:
    spec = params.dataset()
    evaluations = DATA / "evaluation" / spec.name
    predictions = DATA / "predictions" / spec.name
    gt = ground_truth(params)
    results = []
    for method, variants in methods(params.section("train")["runs"]["flows"]).items():
        for variant in variants:
            path = evaluations / method / f"{variant}.json"
            if not path.is_file():
                continue
            if json.loads(path.read_text()).get("failed"):
                results.append(RunResult(column(method), variant, FAIL))
                continue
            trajectories = {seq: (poses, read_poses(prediction_file(predictions / method, seq, variant)))
                            for seq, poses in gt[variant].items()}
            results.append(RunResult(column(method), variant, read_evaluation(path), trajectories))
    paths = build_report(results, DATA / "report" / spec.name, spec.name,
                         f"LS-VO reproduction on {spec.name} ({params.profile} profile)")
    log.info("report: %s", ", ".join(str(p) for p in paths.values()))
