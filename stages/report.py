"""Stage `report`: the paper's Table II/III and figures from the evaluations and trajectories, opened by
the configuration that produced them."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline import experiments
from pipeline.config import Params
from pipeline.evaluation.ground_truth import read_trajectories, variant_ground_truth
from pipeline.evaluation.odometry_io import read_outcome
from pipeline.evaluation.report import build_report
from pipeline.evaluation.report_table import RunResult
from pipeline.evaluation.results import EvaluationFailure
from pipeline.io import sha256_file
from pipeline.references.status import STATUS_NAME, read_status
from pipeline.variants import VARIANTS
from pipeline.versions import library_versions
from stages.common import log


def configuration(params: Params, facts: dict[str, dict]) -> dict:
    """What produced the report: profile, data, the training recipe, the FlowNet weights, where and in which
    precision every run trained and predicted (`facts`: each run's run.json by run name), and the library
    versions."""
    train, spec = params.train, params.test_data
    weights = Path(params.flow.settings["flownet"].checkpoint)
    return {
        "profile": params.profile, "dataset": spec.name, "train_dataset": params.train_dataset,
        "test_sequences": " ".join(spec.test), "seeds": train.seeds,
        "epochs": {arch: params.network(arch).epochs for arch in train.archs},
        "beta": {arch: params.network(arch).beta for arch in train.archs},
        "flow_encoding": {flow: train.encoding[flow] for flow in train.flows}, "flow_scale": train.flow_scale,
        "mirror": {flow: train.mirror[flow] for flow in train.flows},
        "bf_preset": params.flow.settings["bf"].preset,
        "bf_backend": "numba on a CPU, torch on CUDA (brox backend 'auto')",
        "flownet_weights_sha256": sha256_file(weights) if weights.is_file() else "absent",
        "runs": {name: _provenance(run_facts) for name, run_facts in facts.items()},
        "geometric": geometric_priors(params),
        "model_selection": "the last epoch (validation losses per epoch: the training curves)",
        "validation": " ".join(params.train_data.validation) or "none",
        "versions": library_versions(),
    }


def geometric_priors(params: Params) -> dict:
    """What the geometric VO assumed and how often it could not solve a pair (the pair then keeps the
    previous motion), per test group, from the baseline's status.json."""
    settings = params.baseline
    status = read_status(experiments.references_dir(params.test_data.name) / STATUS_NAME)
    scale = ("the ground truth's step length (a diagnosis, not VO)" if settings.scale == "gt" else
             f"the road plane at a camera height of {settings.camera_height} m"
             + (" (the synthetic world's exact height above a flat road: an advantage real roads do not give)"
                if params.test_data.source == "synthetic" else ""))
    held = {group: run.held_pairs() for group, run in sorted(status.items())}
    return {"scale": scale, **held}


def _provenance(facts: dict) -> str:
    """'trained on cpu in float32, predicted on cpu in float32' from a run's run.json."""
    return (f"trained on {facts['train']['device']} in {facts['train']['precision']}, "
            f"predicted on {facts['predict']['device']} in {facts['predict']['precision']}")


def history_key(run: experiments.Run) -> str:
    """'LS-VO (BF) s0': a run's curve in the training-loss figures."""
    return f"{run.label} s{run.seed}"


def histories(runs: list[experiments.Run], facts: dict[str, dict]) -> dict[str, dict[str, list[dict]]]:
    """{training set: {'LS-VO (BF) s0': per-epoch losses}} of every run."""
    out: dict[str, dict[str, list[dict]]] = {}
    for run in runs:
        out.setdefault(run.training, {})[history_key(run)] = facts[run.name]["history"]
    return out


def run(params: Params) -> None:
    spec, train = params.test_data, params.train
    runs = experiments.runs(train.flows, train.archs, train.seeds)
    facts = {run.name: json.loads((experiments.predictions_dir(spec.name, run) / "run.json").read_text())
             for run in runs}
    gt = variant_ground_truth(experiments.variant_index(spec.name), spec.test, experiments.TEST_VARIANTS)
    results = []
    for item in experiments.scored(spec.name, train.flows, train.archs, train.seeds,
                                     params.baseline.scale == "gt"):
        outcome = read_outcome(item.evaluation)
        trajectories = ({} if isinstance(outcome, EvaluationFailure)
                        else read_trajectories(item.predictions, gt[item.variant], item.variant))
        results.append(RunResult(item.label, item.variant, outcome, trajectories, seed=item.seed))
    colours = experiments.colours(train.flows, train.archs, params.baseline.scale == "gt")
    colours |= {history_key(run): colours[run.label] for run in runs}
    paths = build_report(results, experiments.report_dir(spec.name), spec.name,
                         f"LS-VO reproduction on {spec.name} ({params.profile} profile)",
                         configuration(params, facts), histories(runs, facts), trained=runs, colours=colours,
                         drives=next((gt[v] for v in gt if VARIANTS[v].step == 1 and not VARIANTS[v].blurred), {}))
    log.info("report: %s", ", ".join(str(p) for p in paths.values()))
