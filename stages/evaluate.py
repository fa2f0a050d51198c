"""Stage `evaluate`: the KITTI metric of every run and reference on every test variant it is tested on.

Ground truth is the frame store's poses at the variant's kept frames. Output: one JSON per
(method, variant), pooled over the test sequences (paths: `pipeline.experiments`); a failed
geometric run gets a failure record (`odometry_io.EvaluationFailure`) instead of numbers.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.ground_truth import read_trajectories, variant_ground_truth
from pipeline.evaluation.kitti_metric import evaluate_sequences
from pipeline.evaluation.odometry_io import write_evaluation, write_failure
from pipeline.evaluation.results import EvaluationFailure
from pipeline.frames import FrameStore
from pipeline.io import atomic_path, map_per_process
from pipeline.references.status import STATUS_NAME, failed_runs, read_status
from pipeline.variants import step_of
from stages.common import log


def run(params: Params) -> None:
    spec, train = params.test_data, params.train
    status = read_status(experiments.references_dir(spec.name) / STATUS_NAME)
    gt = variant_ground_truth(experiments.variant_index(spec.name), spec.test, experiments.TEST_VARIANTS)
    fps = float(FrameStore(experiments.frame_store(spec.name, spec.test[0])).attrs["fps"]) if spec.test else 10.0
    root = experiments.evaluation_dir(spec.name)
    with atomic_path(root) as out:
        jobs = []
        for item in experiments.scored(spec.name, train.flows, train.archs, train.seeds,
                                     params.baseline.scale == "gt"):
            target = out / item.evaluation.relative_to(root)
            failed = failed_runs(status, item.variant)
            if item.predictions.name == "geometric" and failed:
                reasons = "; ".join(f"{group}: {run.reason}" for group, run in sorted(failed.items()))
                write_failure(target, EvaluationFailure(reasons))
                continue
            jobs.append((item.predictions, item.variant, gt[item.variant], target))
        # evo's RPE is Python-bound (a rotation log per pair): one process per core
        scores = map_per_process(partial(_evaluate, mode=params.evaluate.mode, fps=fps), jobs)
        for (predictions, variant, _, _), (t_err, r_err, segments) in zip(jobs, scores):
            log.info("%-26s %-7s t %6s %%  r %s deg/m  (%d segments)", predictions.name, variant,
                     _fmt(t_err, 2), _fmt(r_err, 4), segments)


def _evaluate(job: tuple[Path, str, dict, Path], mode: str, fps: float) -> tuple[float | None, float | None, int]:
    """Evaluate one (predictions, variant, ground truth, target) and write it; (t %, r deg/m, segments)."""
    predictions, variant, gt, target = job
    evaluation = evaluate_sequences(read_trajectories(predictions, gt, variant), mode=mode, fps=fps,
                                    step=step_of(variant))
    write_evaluation(target, evaluation)
    return evaluation.t_err_pct, evaluation.r_err_deg_per_m, evaluation.segments


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"
