"""The paper's experiment table and the pipeline's data layout: the one home of both.

A *run* is one trained network: flow method x architecture x training set x seed, named
``bf-lsvo-d1d3-s0``. Its *method* (``bf-lsvo``) is a column of the report, its *training* decides
the variants it trains on and the variants it is tested on (the paper's three experiments: train d1
test d1; train d1 + d3, test d2 and blurred d2). The references (geometric VO, zero motion,
constant velocity) are tested on every test variant. Flow methods and architectures are the
registries' (`pipeline.flow.METHODS`, `pipeline.models.ARCHS`: names and labels); which of them
train, and the seeds, come from params.yaml (`train.flows`, `train.archs`, `train.seeds`), which
dvc.yaml's matrices read too; the trainings are the paper's and declared here, once, over the variants of
`pipeline.variants.VARIANTS` (dvc.yaml has one train and one predict group per training).

Every output path of the pipeline is a function below; stages and the report call them, nothing
else spells a path under data/.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from pipeline.errors import InputError
from pipeline.flow import METHODS
from pipeline.models import ARCHS
from pipeline.variants import VARIANTS

DATA = Path("data")


@dataclass(frozen=True)
class Training:
    """One of the paper's trainings: the variants a network trains on and those it is tested on."""

    name: str
    train: tuple[str, ...]
    test: tuple[str, ...]


TRAININGS: dict[str, Training] = {t.name: t for t in (
    Training("d1", train=("d1",), test=("d1",)),
    Training("d1d3", train=("d1", "d3"), test=("d2", "d2blur")),
)}
TRAIN_VARIANTS = tuple(dict.fromkeys(v for t in TRAININGS.values() for v in t.train))
TEST_VARIANTS = tuple(dict.fromkeys(v for t in TRAININGS.values() for v in t.test))  # report rows, in order


def indexed_variants(variants: Iterable[str]) -> tuple[str, ...]:
    """The variants the `variants` stage indexes for `variants` (a blurred one's frames are its unblurred's)."""
    return tuple(dict.fromkeys(VARIANTS[v].unblurred for v in variants))


REFERENCES = ("geometric", "zero", "constant")
REFERENCE_LABELS = {"geometric": "geometric", "zero": "zero motion", "constant": "constant velocity"}
TRIVIAL_LABELS = (REFERENCE_LABELS["zero"], REFERENCE_LABELS["constant"])

# Fixed colours by method (a run's flow-arch, or a reference), so that a column looks the same in every
# figure; ground truth is always black. Other methods take FALLBACK_COLOURS in column order.
METHOD_COLOURS = {
    "geometric": "#7f7f7f",
    "flownet-stvo": "#1f77b4",
    "bf-stvo": "#17becf",
    "flownet-lsvo": "#d62728",
    "bf-lsvo": "#ff7f0e",
    "dis-stvo": "#2ca02c",
    "dis-lsvo": "#e377c2",
    "zero": "#8c564b",
    "constant": "#9467bd",
}
FALLBACK_COLOURS = ("#bcbd22", "#393b79", "#637939", "#843c39", "#7b4173")


@dataclass(frozen=True, order=True)
class Run:
    """One trained network of the experiment table."""

    flow: str
    arch: str
    training: str
    seed: int

    @property
    def name(self) -> str:
        """'bf-lsvo-d1d3-s0': the run's folder under data/models and data/predictions."""
        return f"{self.method}-{self.training}-s{self.seed}"

    @property
    def method(self) -> str:
        """'bf-lsvo': the report column the run belongs to."""
        return f"{self.flow}-{self.arch}"

    @property
    def label(self) -> str:
        """'LS-VO (BF)'."""
        return method_label(self.method)

    @property
    def train_variants(self) -> tuple[str, ...]:
        return TRAININGS[self.training].train

    @property
    def test_variants(self) -> tuple[str, ...]:
        return TRAININGS[self.training].test


def parse_run(name: str) -> Run:
    """'bf-lsvo-d1d3-s0' -> Run('bf', 'lsvo', 'd1d3', 0), validated."""
    parts = name.split("-")
    if (len(parts) != 4 or parts[1] not in ARCHS or parts[2] not in TRAININGS
            or not parts[3].startswith("s") or not parts[3][1:].isdigit()):
        raise InputError(f"bad run name {name!r}: expected FLOW-ARCH-TRAINING-sSEED with ARCH in "
                         f"{tuple(ARCHS)}, TRAINING in {tuple(TRAININGS)}, e.g. bf-lsvo-d1d3-s0")
    return Run(parts[0], parts[1], parts[2], int(parts[3][1:]))


def runs(flows: Iterable[str], archs: Iterable[str], seeds: Iterable[int]) -> list[Run]:
    """Every run of the table, in report order (flow, architecture, training, seed)."""
    return [Run(f, a, t, s) for f, a, t, s in itertools.product(flows, archs, TRAININGS, seeds)]


def method_label(method: str) -> str:
    """'bf-lsvo' -> 'LS-VO (BF)'; 'geometric' -> 'geometric'."""
    if method in REFERENCE_LABELS:
        return REFERENCE_LABELS[method]
    flow, arch = method.split("-")
    return f"{ARCHS[arch].label} ({METHODS[flow].label if flow in METHODS else flow})"


def colours(flows: Iterable[str], archs: Iterable[str], gt_scale: bool = False) -> dict[str, str]:
    """{column label: colour} of every column the runs of `flows` x `archs` and the references make, in
    report order: METHOD_COLOURS for the known methods, the others FALLBACK_COLOURS in turn."""
    methods = [f"{flow}-{arch}" for flow in flows for arch in archs]
    labels = [method_label(m) for m in methods] + [reference_label(name, gt_scale) for name in REFERENCES]
    unknown = itertools.cycle(FALLBACK_COLOURS)
    return {label: METHOD_COLOURS.get(method) or next(unknown) for label, method in zip(labels, [*methods, *REFERENCES])}


def variant_label(variant: str) -> str:
    """'d2blur' -> 'd2 + blur'."""
    return VARIANTS[variant].label if variant in VARIANTS else variant


# --- data layout ----------------------------------------------------------------------------------


def raw_dir(dataset: str) -> Path:
    return DATA / "raw" / dataset


def frames_dir(dataset: str) -> Path:
    return DATA / "frames" / dataset


def frame_store(dataset: str, sequence: str) -> Path:
    return frames_dir(dataset) / f"{sequence}.h5"


def variants_dir(dataset: str) -> Path:
    return DATA / "variants" / dataset


def variant_index(dataset: str) -> Path:
    """The d1/d2/d3 index of every frame store."""
    return variants_dir(dataset) / "index.json"


def blur_dir(dataset: str) -> Path:
    """The blurred variants' frame stores and their index.json."""
    return variants_dir(dataset) / "blur"


def flow_store(dataset: str, method: str, variant: str) -> Path:
    return DATA / "flow" / dataset / method / f"{variant}.zarr"


def model_dir(dataset: str, run: Run) -> Path:
    """model.pt and log.csv of one run trained on `dataset`."""
    return DATA / "models" / dataset / run.name


def predictions_dir(dataset: str, run: Run) -> Path:
    """<seq>_<variant>.txt trajectories of one run on `dataset`'s test sequences."""
    return DATA / "predictions" / dataset / run.name


def references_dir(dataset: str) -> Path:
    """<reference>/<seq>_<variant>.txt and status.json of the reference methods."""
    return DATA / "predictions" / dataset / "references"


def evaluation_dir(dataset: str) -> Path:
    return DATA / "evaluation" / dataset


def run_evaluation(dataset: str, run: Run, variant: str) -> Path:
    return evaluation_dir(dataset) / run.name / f"{variant}.json"


def reference_evaluation(dataset: str, reference: str, variant: str) -> Path:
    return evaluation_dir(dataset) / "references" / reference / f"{variant}.json"


def report_dir(dataset: str) -> Path:
    return DATA / "report" / dataset


class Scored(NamedTuple):
    """One set of trajectories the evaluation scores: a run or a reference on one test variant."""

    label: str              # the report column, e.g. 'LS-VO (BF)'
    seed: int | None        # the run's seed; None for references
    predictions: Path       # folder of <seq>_<variant>.txt
    evaluation: Path        # its metric JSON
    variant: str


def scored(dataset: str, flows: Iterable[str], archs: Iterable[str], seeds: Iterable[int],
           gt_scale: bool = False) -> list[Scored]:
    """Everything the evaluation scores and the report shows, in report order: each run on its test
    variants, then each reference on every test variant (gt_scale: the geometric VO took its scale
    from the ground truth, and its column says so)."""
    rows = [Scored(run.label, run.seed, predictions_dir(dataset, run), run_evaluation(dataset, run, variant), variant)
            for run in runs(flows, archs, seeds) for variant in run.test_variants]
    return rows + [Scored(reference_label(name, gt_scale), None, references_dir(dataset) / name,
                          reference_evaluation(dataset, name, variant), variant)
                   for name in REFERENCES for variant in TEST_VARIANTS]


def reference_label(name: str, gt_scale: bool = False) -> str:
    """'geometric', or 'geometric (GT scale)' when its scale came from the ground truth (a diagnosis)."""
    return f"{REFERENCE_LABELS[name]} (GT scale)" if gt_scale and name == "geometric" else REFERENCE_LABELS[name]
