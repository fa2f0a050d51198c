"""Stage `prepare`: raw sequences -> one resized HDF5 frame store per sequence."""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.frames import write_frame_store
from pipeline.io import map_per_core
from stages.common import log, open_sequences, progress_bar


def run(params: Params, dataset: str | None = None) -> None:
    spec = params.spec(dataset)
    sequences = open_sequences(spec)
    total = sum(len(s) for s in sequences)
    log.info("prepare %s: %d sequences, %d frames -> %dx%d %s", spec.name, len(sequences), total,
             spec.width, spec.height, "colour" if spec.color else "grey")
    with progress_bar(total, f"prepare {spec.name}") as advance:
        # A sequence per core: PNG decoding and resizing release the GIL.
        map_per_core(lambda sequence: write_frame_store(experiments.frame_store(spec.name, sequence.name), sequence,
                                                        spec.width, spec.height, spec.color, progress=advance),
                     sequences)
