"""Stage `flownet_pretrain`: FlowNet weights pretrained on synthetic pairs with exact flow.

The embedded default of the FlowNet flow (no public weights can be downloaded here): FlyingChairs-
like pairs mixed with pairs of the rendered driving world's training sequences. A public checkpoint
imported with `lsvo flownet import` at the same path replaces it.
"""

from __future__ import annotations

from pipeline.config import Params
from pipeline.datasets.synthetic.pairs import cycle_random, driving_pairs
from pipeline.flow.flownet.pretrain import pretrain
from stages.common import log, quiet


def run(params: Params) -> None:
    section = params.section("flownet")
    world = params.dataset("synthetic")
    height, width = section["size"]
    seed = int(section["seed"])
    pool = driving_pairs(world.raw, world.train, width, height, int(section["driving_pairs"]), seed=seed)
    info = pretrain(
        params.section("flow")["flownet"]["checkpoint"], variant=section["variant"], width=float(section["width"]),
        steps=int(section["steps"]), batch_size=int(section["batch_size"]), lr=float(section["lr"]),
        lr_schedule=section["lr_schedule"],
        size=(height, width), seed=seed, n_pairs=section.get("chairs_pairs"),
        extra_pairs=cycle_random(pool, seed), extra_fraction=float(section["driving_fraction"]), progress=not quiet(),
    )
    log.info("FlowNet%s pretrained: %s", section["variant"], {k: v for k, v in info.items() if k != "training"})
