"""Stage `flownet_pretrain`: FlowNet weights pretrained on synthetic pairs with exact flow.

The embedded default of the FlowNet flow (no public weights can be downloaded here): FlyingChairs-
like pairs mixed with pairs of the rendered driving world's training sequences. A public checkpoint
imported with `lsvo flownet import` at the same path replaces it.
"""

from __future__ import annotations

from pipeline import experiments
from pipeline.config import Params
from pipeline.datasets.synthetic.pairs import cycle_random, driving_pairs
from pipeline.flow.flownet.pretrain import pretrain
from stages.common import log, quiet


def run(params: Params) -> None:
    settings = params.flownet
    world = params.spec("synthetic")
    height, width = settings.size
    pool = driving_pairs(experiments.raw_dir(world.name), world.train, width, height, settings.driving_pairs,
                         seed=settings.seed)
    info = pretrain(
        params.flow.flownet.checkpoint, variant=settings.variant, width=settings.width, steps=settings.steps,
        batch_size=settings.batch_size, lr=settings.lr, lr_schedule=settings.lr_schedule, size=(height, width),
        seed=settings.seed, n_pairs=settings.chairs_pairs, extra_pairs=cycle_random(pool, settings.seed),
        extra_fraction=settings.driving_fraction, progress=not quiet(),
    )
    log.info("FlowNet%s pretrained: %s", settings.variant, {k: v for k, v in info.items() if k != "training"})
