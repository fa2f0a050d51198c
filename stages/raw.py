"""Stage `data`: get the raw image sequences of a dataset (default: the active one) into data/raw/<dataset>.

The source in params decides: `synthetic` renders the built-in world, `download` fetches the
official archives, anything else is a folder holding a local copy to import (validated, linked).
"""

from __future__ import annotations

from pathlib import Path

from pipeline import experiments
from pipeline.config import Params
from stages.common import log, quiet


def run(params: Params, dataset: str | None = None) -> None:
    spec = params.spec(dataset)
    target = experiments.raw_dir(spec.name)
    if spec.source == "synthetic":
        from pipeline.datasets.synthetic import render_dataset

        synth = params.synth
        frames = {name: synth.frames_of(name) for name in spec.sequences}
        mirrored = synth.mirrored(spec.train)
        log.info("render the synthetic world: %d sequences, %d frames (%s); drives mirrored: %s", len(spec.sequences),
                 sum(frames.values()), ", ".join(f"{k} {v}" for k, v in frames.items()), ", ".join(sorted(mirrored)) or "none")
        render_dataset(target, sequences=spec.sequences, frames=frames, width=synth.width,
                       height=synth.height, seed=synth.seed, workers=synth.workers, progress=not quiet(),
                       camera=spec.camera, mirrored=mirrored)
    elif spec.layout == "malaga":
        from pipeline.datasets.malaga import download_malaga, import_malaga

        if spec.source == "download":
            download_malaga(target, extracts=spec.sequences, progress=not quiet())
        else:
            import_malaga(Path(spec.source), target, extracts=spec.sequences, mode="link")
    else:
        from pipeline.datasets.download import download_kitti, import_kitti

        if spec.source == "download":
            parts = ("poses", "calib", "color" if spec.color else "gray")
            if spec.frames is not None:  # the whole archives into data/raw/kitti, then the first frames from there
                full = experiments.raw_dir("kitti")
                download_kitti(full, parts=parts, sequences=spec.sequences, progress=not quiet())
                import_kitti(full, target, sequences=spec.sequences, camera=spec.camera, mode="link", frames=spec.frames)
            else:
                download_kitti(target, parts=parts, sequences=spec.sequences, progress=not quiet())
        else:
            import_kitti(Path(spec.source), target, sequences=spec.sequences, camera=spec.camera, mode="link",
                         frames=spec.frames)
