"""Stage `blur`: Gaussian-blurred d2 frames of the test sequences (experiment 3)."""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.variants import BLURRED, group_name, write_blurred_variant, write_index
from stages.common import log, open_sequences


def run(params: Params) -> None:
    spec, blur = params.test_data, params.blur
    folder = experiments.blur_dir(spec.name)
    index = {}
    for sequence in open_sequences(spec):
        if sequence.name not in spec.test:
            continue
        for variant in BLURRED:
            out = folder / f"{group_name(sequence.name, variant)}.h5"
            index[group_name(sequence.name, variant)] = write_blurred_variant(
                out, sequence, experiments.frame_store(spec.name, sequence.name), variant, blur.radius, blur.at)
    write_index(folder / "index.json", index)
    log.info("blur %s: %d blurred groups, radius %s at %s resolution", spec.name, len(index), blur.radius, blur.at)
