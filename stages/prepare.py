"""Stage `prepare`: raw sequences -> one resized HDF5 frame store per sequence."""

from __future__ import annotations

from pipeline.config import Params
from pipeline.datasets import open_raw_sequence
from pipeline.frames import write_frame_store
from pipeline.io import map_per_core
from stages.common import log, progress_bar


def open_sequences(params: Params):
    """The active dataset's raw sequences, validated, in params order."""
    spec = params.dataset()
    return [open_raw_sequence(spec.layout, spec.raw, name, spec.camera, spec.poses, dataset=spec.name)
            for name in spec.sequences]


def run(params: Params) -> None:
    spec = params.dataset()
    sequences = open_sequences(params)
    total = sum(len(s) for s in sequences)
    log.info("prepare %s: %d sequences, %d frames -> %dx%d %s", spec.name, len(sequences), total,
             spec.width, spec.height, "colour" if spec.color else "grey")
    with progress_bar(total, f"prepare {spec.name}") as advance:
        # A sequence per core: PNG decoding and resizing release the GIL.
        map_per_core(lambda sequence: write_frame_store(spec.frame_store(sequence.name), sequence, spec.width,
                                                        spec.height, spec.color, progress=advance), sequences)
