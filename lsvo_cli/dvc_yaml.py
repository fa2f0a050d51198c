"""dvc.yaml's derived stages, written from the records: the flow stores, the trainings and the predictions.

The stages that repeat per variant, per flow method and per training are not written by hand: each
is a template of this module filled from `pipeline.variants.VARIANTS`, the flow registry
(`pipeline.flow.METHODS`) and the experiment table (`pipeline.experiments.TRAININGS`):

- ``flow`` (every classic method of flow.methods x the unblurred variants) and ``flow_blur`` (the
  blurred ones, from the blur stage's frames); ``flow_<method>`` and ``flow_<method>_blur`` for each
  method that computes from a checkpoint (its file a dep);
- ``train_<training>`` (the stores of its train variants) and ``predict_<training>`` (its model and the
  stores of its test variants), each a matrix over train.flows x train.archs x train.seeds.

The other stages (data, frames, evaluation, report...) are written in dvc.yaml. `expected` is the whole
file as it should be: the derived block (between `BEGIN` and `END`) rewritten, then every stage's code
deps (`lsvo_cli.deps.rewrite`); `lsvo dvc-yaml` checks dvc.yaml against it, `--write` writes it.
A new test variant or training is its record and `lsvo dvc-yaml --write`.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from lsvo_cli.deps import rewrite, stage_fingerprint
from pipeline import experiments
from pipeline.experiments import Run
from pipeline.flow import METHODS
from pipeline.variants import VARIANTS

BEGIN = "  # >>> derived stages: written by `lsvo dvc-yaml --write` (lsvo_cli/dvc_yaml.py); edit the records, not these\n"
END = "  # <<< end of the derived stages\n"
RESOLVED = "data/params.resolved.yaml"
TRAIN_PARAMS = ("train_dataset", "datasets.${train_dataset}.train", "datasets.${train_dataset}.validation",
                "train.encoding.${item.flow}", "train.flow_scale", "train.color_max_norm", "train.rotation",
                "train.buffer_chunks", "train.precision", "train.network", "train.mirror.${item.flow}", "train.phases",
                "train.${item.arch}")
PREDICT_PARAMS = ("dataset", "train_dataset", "datasets.${dataset}.test")
RUN_MATRIX = {"flow": "${train.flows}", "arch": "${train.archs}", "seed": "${train.seeds}"}


def flowed_variants(blurred: bool) -> list[str]:
    """The variants with flow stores (every train and test variant of a training), blurred or not, in
    `VARIANTS` order."""
    used = set(experiments.TRAIN_VARIANTS) | set(experiments.TEST_VARIANTS)
    return [name for name, variant in VARIANTS.items() if name in used and variant.blurred == blurred]


def _stage(root: Path, matrix: dict, cmd: str, data: list[str], params: list[str], outs: list[str],
           plots: list | None = None) -> dict:
    """One stage: its deps are `data` and the fingerprint of the code `cmd` runs."""
    stage = {"matrix": matrix, "cmd": cmd, "deps": [stage_fingerprint(root, cmd), *data],
             "params": [{RESOLVED: params}], "outs": outs}
    if plots:
        stage["plots"] = plots
    return stage


def flow_stages(root: Path, checkpoints: dict[str, str]) -> dict[str, dict]:
    """The flow-store stages: classic methods over flow.methods, each checkpoint method on its own
    (its weights `checkpoints[name]`, read from params.yaml's flow.<name>.checkpoint)."""
    frames = {False: "data/variants/${item.dataset}/index.json", True: "data/variants/${item.dataset}/blur"}
    stages = {}
    methods = [(None, "flow", "${item.method}")] + [
        (method, f"flow_{name}", name) for name, method in METHODS.items() if method.checkpoint]
    for method, stem, name in methods:
        for blurred in (False, True):
            variants = flowed_variants(blurred)
            if not variants:
                continue
            matrix = {"dataset": "${build.datasets}", **({} if method else {"method": "${flow.methods}"}),
                      "variant": Inline(variants)}
            weights = [checkpoints[name]] if method else []
            stages[stem + ("_blur" if blurred else "")] = _stage(
                root, matrix, f"lsvo flow compute --dataset ${{item.dataset}} --method {name} --variant ${{item.variant}}",
                [frames[blurred], *weights], ["datasets.${item.dataset}", "flow.chunk", "flow.dtype", f"flow.{name}"],
                [str(experiments.flow_store("${item.dataset}", name, "${item.variant}"))])
    return stages


def run_stages(root: Path) -> dict[str, dict]:
    """train_<training> and predict_<training> for each training of the experiment table."""
    # DVC's placeholders in the run's fields: its name and folders come out as dvc.yaml templates
    runs = {t.name: Run("${item.flow}", "${item.arch}", t.name, "${item.seed}")  # type: ignore[arg-type]
            for t in experiments.TRAININGS.values()}
    stages = {}
    for training in experiments.TRAININGS.values():
        model = str(experiments.model_dir("${train_dataset}", runs[training.name]))
        stages[f"train_{training.name}"] = _stage(
            root, RUN_MATRIX, f"lsvo train --run {runs[training.name].name}",
            [str(experiments.flow_store("${train_dataset}", "${item.flow}", v)) for v in training.train],
            list(TRAIN_PARAMS), [f"{model}/model.pt"], [{f"{model}/log.csv": {"x": "epoch"}}])
    for training in experiments.TRAININGS.values():
        run = runs[training.name]
        stages[f"predict_{training.name}"] = _stage(
            root, RUN_MATRIX, f"lsvo predict --run {run.name}",
            [f"{experiments.model_dir('${train_dataset}', run)}/model.pt",
             *(str(experiments.flow_store("${dataset}", "${item.flow}", v)) for v in training.test)],
            list(PREDICT_PARAMS), [str(experiments.predictions_dir("${dataset}", run))])
    return stages


class _Dumper(yaml.SafeDumper):
    """dvc.yaml's style: block lists indented under their key, short matrix lists inline."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


class Inline(list):
    """A list dvc.yaml writes on one line: `variant: [d1, d2, d3]`."""


_Dumper.add_representer(Inline, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))


def derived_block(root: Path) -> str:
    """The derived stages as dvc.yaml text (two-space indented under `stages:`), between BEGIN and END."""
    params = yaml.safe_load((root / "params.yaml").read_text())
    checkpoints = {name: params["flow"][name]["checkpoint"] for name, m in METHODS.items() if m.checkpoint}
    stages = {**flow_stages(root, checkpoints), **run_stages(root)}
    body = "\n".join(
        yaml.dump({name: spec}, Dumper=_Dumper, sort_keys=False, width=200, indent=2) for name, spec in stages.items())
    return BEGIN + "".join(f"  {line}\n" if line else "\n" for line in body.splitlines()) + END


def expected(root: Path) -> str:
    """root/dvc.yaml with its derived block rewritten from the records and every stage's code deps exact."""
    text = (root / "dvc.yaml").read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"{root / 'dvc.yaml'}: no derived block (one line {BEGIN.strip()!r}, then {END.strip()!r})")
    head, rest = text.split(BEGIN)
    tail = rest.split(END)[1]
    return rewrite(root, head + derived_block(root) + tail)
