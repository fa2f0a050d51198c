"""Stage `variants`: d1/d2/d3 index lists into the frame stores (no frames copied)."""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.variants import build_index, write_index
from stages.common import log


def run(params: Params, dataset: str | None = None) -> None:
    spec = params.spec(dataset)
    wanted: dict[str, list[str]] = {}
    # training and validation sequences get the trainings' variants, test sequences the tests' (their frames)
    for sequences, variants in ((spec.train + spec.validation, experiments.TRAIN_VARIANTS),
                                (spec.test, experiments.TEST_VARIANTS)):
        for variant in experiments.indexed_variants(variants):
            wanted.setdefault(variant, [])
            wanted[variant] += [s for s in sequences if s not in wanted[variant]]
    stores = {s: experiments.frame_store(spec.name, s) for s in spec.sequences}
    # train.phases: all gives the training and validation sequences a step-k variant's k phases
    every_phase = ({v: spec.train + spec.validation for v in experiments.TRAIN_VARIANTS}
                   if params.train.phases == "all" else {})
    index = build_index(stores, wanted, every_phase)
    write_index(experiments.variant_index(spec.name), index)
    log.info("variants %s: %d groups (%s)", spec.name, len(index), ", ".join(f"{v}: {len(s)}" for v, s in wanted.items()))
