"""Stage `data`: get the raw image sequences of the active dataset into data/raw/<dataset>.

The source in params decides: `synthetic` renders the built-in world, `download` fetches the
official archives, anything else is a folder holding a local copy to import (validated, linked).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.config import Params
from stages.common import log, quiet


def run(params: Params) -> None:
    spec = params.dataset()
    if spec.source == "synthetic":
        from pipeline.datasets.synthetic import render_dataset

        synth = params.section("synth")
        log.info("render the synthetic world: %d sequences x %d frames", len(spec.sequences), synth["frames"])
        render_dataset(spec.raw, sequences=spec.sequences, frames=int(synth["frames"]), width=int(synth["width"]),
                       height=int(synth["height"]), seed=int(synth["seed"]), workers=int(synth["workers"]),
                       progress=not quiet())
    elif spec.layout == "malaga":
        from pipeline.datasets.malaga import download_malaga, import_malaga

        if spec.source == "download":
            download_malaga(spec.raw, extracts=spec.sequences, progress=not quiet())
        else:
            import_malaga(Path(spec.source), spec.raw, extracts=spec.sequences, mode="link")
    else:
        from pipeline.datasets.download import download_kitti, import_kitti

        if spec.source == "download":
            parts = ("poses", "calib", "color" if spec.color else "gray")
            download_kitti(spec.raw, parts=parts, sequences=spec.sequences, progress=not quiet())
        else:
            import_kitti(Path(spec.source), spec.raw, sequences=spec.sequences, camera=spec.camera, mode="link")
