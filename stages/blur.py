"""Stage `blur`: Gaussian-blurred d2 frames of the test sequences (experiment 3)."""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.frames import FrameStore
from pipeline.variants import BLURRED, blur_radius, group_name, write_blurred_variant, write_index
from stages.common import log, open_sequences


def run(params: Params, dataset: str | None = None) -> None:
    spec, blur = params.spec(dataset), params.blur
    folder = experiments.blur_dir(spec.name)
    index = {}
    for sequence in open_sequences(spec):
        if sequence.name not in spec.test:
            continue
        store = experiments.frame_store(spec.name, sequence.name)
        with FrameStore(store) as frames:
            radius = blur_radius(blur.radius, blur.reference_width, int(frames.attrs["native_width"]), blur.at,
                                 int(frames.attrs["width"]))
        for variant in BLURRED:
            out = folder / f"{group_name(sequence.name, variant)}.h5"
            index[group_name(sequence.name, variant)] = write_blurred_variant(out, sequence, store, variant, radius,
                                                                              blur.at)
        log.info("blur %s %s: radius %d px at %s resolution (%s at %d px wide frames)", spec.name, sequence.name,
                 radius, blur.at, blur.radius, blur.reference_width)
    write_index(folder / "index.json", index)
